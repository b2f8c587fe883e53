"""rebartie shared core: what every service uses."""

SCHEMA_VERSION = 1
