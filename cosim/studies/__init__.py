"""HFV studies built on the engine: sensitivity, campaigns, the global claim, scheme study, summary, plots."""
