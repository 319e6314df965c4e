"""Playing episodes: the messages between driver and workers (`protocol`), the `Evaluator` a
worker holds (`rollout`) and K episodes at once in lockstep (`lockstep`). No Ray here: the
runtime calls these."""
