"""rebartie sequencer service (being built)."""
