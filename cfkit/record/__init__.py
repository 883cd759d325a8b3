"""Data collection: flight plans, sequence scripts, `cfkit record` (a mission on `cfkit.flight`), `generate`."""
