"""Policies: networks whose parameters live in one flat buffer (`networks`), their K-slot lockstep
forms (`lockstep_nets`), the policy state besides θ (`state`) and observation normalisation
(`obs_norm`). No Ray here."""
