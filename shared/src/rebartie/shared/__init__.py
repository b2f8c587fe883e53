"""rebartie shared core: what every service uses."""

SCHEMA_VERSION = 1
NODE_CROP_RADIUS_M = 0.06  # ball radius of the rebar cloud around a node, as the node model sees it
