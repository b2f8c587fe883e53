"""rebartie sequencer: the job API, the job store, the orchestration of one job over the
services, and a Rerun recording of every job.

Serves HTTP (`api.py`, assembled in `main.py`); calls `rebartie/pose_sampler/sample` and
`rebartie/perception/nodes` on the bus (`bus_services.py`); publishes progress on
`rebartie/jobs/<id>/events`.
"""
