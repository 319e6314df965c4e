"""Reading results: evaluation files and the paper's Table 1 with Mann–Whitney U
(`evaluations`), rliable's aggregates over runs and games (`aggregate`), training curves
(`curves`). No Ray here."""
