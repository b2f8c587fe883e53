"""rebartie perception service (being built)."""
