"""rebartie pose_sampler service (being built)."""
