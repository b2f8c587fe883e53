#!/usr/bin/env bash
# The main job on the embedded default: a generated 16-node scan with 4 obstacles, planned
# by the whole stack (perception, pose sampler and sequencer as separate processes on a
# Zenoh bus), submitted over HTTP, scored against its ground truth, with a Rerun recording.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-out/demo}
rebartie=.venv/bin/rebartie
rm -rf "$out" && mkdir -p "$out"

echo "== 1. a 16-node scan with 4 obstacles (suite test-8, scene 0), with its ground truth"
$rebartie generate --suite test-8 --count 1 --out "$out"
scan=$(ls "$out"/*.ply | head -n 1)
truth=${scan%.ply}.json

port=$(.venv/bin/python -c "import socket; s=socket.socket(); s.bind(('127.0.0.1', 0)); print(s.getsockname()[1])")
url=http://127.0.0.1:$port
echo "== 2. the stack: rebartie serve --port $port --data-dir $out/data (log: $out/serve.log)"
$rebartie serve --port "$port" --data-dir "$out/data" > "$out/serve.log" 2>&1 &
stack=$!
stop_stack() { kill -TERM "$stack" 2>/dev/null && wait "$stack" 2>/dev/null || true; }
trap stop_stack EXIT
ready() { .venv/bin/python -c "import httpx, sys; sys.exit(httpx.get('$url/readyz').status_code != 200)" 2>/dev/null; }
for _ in $(seq 180); do
  ready && break
  kill -0 "$stack" 2>/dev/null || { cat "$out/serve.log"; exit 1; }
  sleep 1
done
ready || { echo "the stack did not get ready"; exit 1; }

echo "== 3. POST /jobs with the scan, then follow the job"
$rebartie submit "$scan" --url "$url" --wait --recording "$out/job.rrd" --json > "$out/job.json"
echo "== 4. the tying poses in order, against the ground truth"
.venv/bin/python - "$out/job.json" <<'PY'
import json, sys
result = json.load(open(sys.argv[1]))["result"]
print(f"T_prev from {result['t_prev_source']}; {len(result['nodes'])} nodes in tying order:")
for node in result["nodes"]:
    p, q = node["pose"]["position"], node["pose"]["quat_xyzw"]
    print(f"  {node['index']:2d}  position [{p[0]:+.4f} {p[1]:+.4f} {p[2]:+.4f}] m"
          f"  quat_xyzw [{q[0]:+.3f} {q[1]:+.3f} {q[2]:+.3f} {q[3]:+.3f}]"
          f"  confidence {node['confidence']:.2f}"
          f"{'  on its bars' if node.get('refined') else ''}"
          f"{', at the center' if node.get('anchored') else ''}")
PY
$rebartie score "$out/job.json" "$truth"
stop_stack
trap - EXIT
echo "== done: the job's recording is $out/job.rrd; replay it with .venv/bin/rerun $out/job.rrd"
