// The 3D view of one job (?job=<id>): the Rerun web viewer, fed the job's recording through
// a channel: all of it for a finished job, or as it is written (&live=1) for a running one.
import { call } from "./api.js";

const params = new URLSearchParams(location.search);
const jobId = params.get("job");
const status = document.getElementById("viewer-status");
const NARROW_PX = 700; // below this the viewer's side panels would hide the scene

function say(state, text) {
  document.body.dataset.state = state;
  status.textContent = text;
}

function panels() {
  const narrow = window.innerWidth < NARROW_PX;
  return narrow
    ? { top: "Hidden", blueprint: "Hidden", selection: "Hidden", time: "Collapsed" }
    : { top: "Hidden", blueprint: "Collapsed", selection: "Collapsed", time: "Collapsed" };
}

async function startViewer() {
  await wasm_bindgen({ module_or_path: "/console/viewer/re_viewer_bg.wasm" });
  const handle = new wasm_bindgen.WebHandle({
    hide_welcome_screen: true,
    persist: false,
    enable_history: false,
    panel_state_overrides: panels(),
  });
  await handle.start(document.getElementById("canvas"));
  return handle;
}

// An .rrd stream: a 12-byte stream header, then messages, each a 16-byte header (kind,
// payload length: u64 little-endian) and its payload; kind 0 ends the stream (a footer
// follows). The viewer decodes each send as a stream of its own, so a recording still
// being written is sent as pieces: the stream header with the messages complete so far.
const STREAM_HEADER_BYTES = 12;
const MESSAGE_HEADER_BYTES = 16;
const END_OF_STREAM = 0n;

/** The length of the whole messages at the start of `bytes`, and whether the end came. */
function wholeMessages(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  let offset = 0;
  while (offset + MESSAGE_HEADER_BYTES <= bytes.byteLength) {
    const kind = view.getBigUint64(offset, true);
    if (kind === END_OF_STREAM) return { length: offset, ended: true };
    const next = offset + MESSAGE_HEADER_BYTES + Number(view.getBigUint64(offset + 8, true));
    if (next > bytes.byteLength) break;
    offset = next;
  }
  return { length: offset, ended: false };
}

function joined(first, second) {
  const both = new Uint8Array(first.byteLength + second.byteLength);
  both.set(first);
  both.set(second, first.byteLength);
  return both;
}

/** Send the recording at `path` to the viewer as it arrives, in self-contained pieces. */
async function feed(handle, path) {
  const response = await call(path);
  const channel = `job-${jobId}`;
  handle.open_channel(channel, jobId);
  const reader = response.body.getReader();
  let header = null;
  let pending = new Uint8Array(0);
  let sent = 0;
  for (;;) {
    const { done, value } = await reader.read();
    if (done) break;
    pending = joined(pending, value);
    if (!header && pending.byteLength >= STREAM_HEADER_BYTES) {
      header = pending.slice(0, STREAM_HEADER_BYTES);
      pending = pending.slice(STREAM_HEADER_BYTES);
    }
    if (!header) continue;
    const { length, ended } = wholeMessages(pending);
    if (length > 0) {
      handle.send_rrd_to_channel(channel, joined(header, pending.subarray(0, length)));
      sent += length;
      pending = pending.slice(length);
      document.body.dataset.bytes = String(sent);
    }
    if (ended) break;
  }
  handle.close_channel(channel);
}

async function main() {
  if (!/^[0-9a-f]{32}$/.test(jobId || "")) return say("error", "No job given.");
  const handle = await startViewer();
  say("ready", "");
  const live = params.has("live") ? "/live" : "";
  await feed(handle, `/jobs/${jobId}/recording${live}`);
  document.body.dataset.loaded = "true";
  if (handle.has_panicked()) say("error", `The viewer stopped: ${handle.panic_message()}`);
}

main().catch((error) => say("error", `No 3D view: ${error.detail || error.message}`));
