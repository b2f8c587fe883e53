// The sidebar: a scan upload with the job's params, and the jobs, newest first, with their
// status and stages, kept live from each running job's events.
import { ApiError, getJson, jobEvents } from "./api.js";
import { el, FINAL, milliseconds, statusBadge, when } from "./dom.js";

const LIST_POLL_MS = 4000;
const STAGE_CHIPS = ["predetect", "perception", "sampling", "result"];

function field(label, input, hint) {
  return el("label", { class: "field" }, el("span", {}, label), input, hint && el("small", {}, hint));
}

function paramsOf(form) {
  const params = {};
  const value = (name) => form.elements[name].value.trim();
  if (value("order")) params.order = value("order");
  if (value("n_samples")) params.n_samples = Number(value("n_samples"));
  if (value("seed")) params.seed = Number(value("seed"));
  if (value("units") !== "auto") params.units = value("units");
  if (value("camera_to_robot")) params.camera_to_robot = JSON.parse(value("camera_to_robot"));
  if (value("extra")) Object.assign(params, JSON.parse(value("extra")));
  return params;
}

function uploadForm(onQueued) {
  const file = el("input", { type: "file", name: "scan", id: "scan-file", required: true });
  const message = el("p", { class: "form-message", id: "upload-message", role: "status" });
  const drop = el(
    "div",
    { class: "drop", id: "drop-zone" },
    el("strong", {}, "Drop a scan here"),
    el("span", { class: "muted" }, "or choose a file (.ply, .pcd, .xyz, .npz, …)"),
    file,
  );
  drop.addEventListener("dragover", (event) => (event.preventDefault(), drop.classList.add("over")));
  drop.addEventListener("dragleave", () => drop.classList.remove("over"));
  drop.addEventListener("drop", (event) => {
    event.preventDefault();
    drop.classList.remove("over");
    file.files = event.dataTransfer.files;
  });
  const form = el(
    "form",
    { class: "card upload", id: "upload-form" },
    el("h2", {}, "New job"),
    drop,
    el(
      "details",
      { class: "params" },
      el("summary", {}, "Parameters"),
      field("Tying order", el("input", { name: "order", placeholder: "paper", list: "orders" })),
      el("datalist", { id: "orders" }, el("option", { value: "paper" }), el("option", { value: "serpentine" })),
      field("Samples per node", el("input", { name: "n_samples", type: "number", min: 1, max: 4096 })),
      field("Seed", el("input", { name: "seed", type: "number", min: 0, value: 0 })),
      field(
        "Scan units",
        el("select", { name: "units" }, ...["auto", "m", "cm", "mm"].map((u) => el("option", { value: u }, u))),
      ),
      field(
        "Camera to robot",
        el("textarea", { name: "camera_to_robot", rows: 2, placeholder: '{"position": [0,0,0], "quat_xyzw": [0,0,0,1]}' }),
        "the scan frame's pose in the robot frame; poses come back in the robot frame",
      ),
      field("More params (JSON)", el("textarea", { name: "extra", rows: 2, placeholder: '{"perception": {}}' })),
    ),
    el("button", { type: "submit", id: "upload-button" }, "Plan this scan"),
    message,
  );
  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    message.className = "form-message";
    let params;
    try {
      params = paramsOf(form);
    } catch (error) {
      message.textContent = `Parameters are not JSON: ${error.message}`;
      message.classList.add("error");
      return;
    }
    const body = new FormData();
    body.append("scan", file.files[0]);
    body.append("params", JSON.stringify(params));
    message.textContent = "Uploading…";
    try {
      const job = await getJson("/jobs", { method: "POST", body });
      message.textContent = `Queued job ${job.id.slice(0, 8)} (${job.scan.points} points)`;
      form.reset();
      onQueued(job);
    } catch (error) {
      if (!(error instanceof ApiError) || error.status === 401) throw error;
      message.textContent = `Refused: ${error.detail}`;
      message.classList.add("error");
    }
  });
  return form;
}

function stageChips(job, live) {
  return el(
    "span",
    { class: "stages" },
    STAGE_CHIPS.map((stage) => {
      const ms = job.timings.stages_ms[stage];
      const state = ms !== undefined ? "done" : live[stage] || "";
      return el("span", { class: `chip ${state}`, title: stage }, stage, ms !== undefined ? ` ${milliseconds(ms)}` : "");
    }),
  );
}

function jobRow(job, selected, live) {
  const nodes = job.result ? `${job.result.nodes.length} nodes` : job.error ? job.error.code : "";
  const flagged = job.result ? job.result.nodes.filter((n) => n.needs_review).length : 0;
  return el(
    "li",
    { class: `job-row ${job.id === selected ? "selected" : ""}`, dataset: { job: job.id, status: job.status } },
    el(
      "a",
      { href: `#/jobs/${job.id}` },
      el("span", { class: "row-top" }, statusBadge(job.status), el("strong", {}, job.scan.name || job.id.slice(0, 8))),
      el(
        "span",
        { class: "row-meta muted" },
        when(job.created_at),
        " · ",
        nodes,
        flagged ? el("span", { class: "flag" }, ` · ${flagged} to review`) : null,
        job.timings.stages_ms.total ? ` · ${milliseconds(job.timings.stages_ms.total)}` : "",
      ),
      stageChips(job, live[job.id] || {}),
    ),
  );
}

/** Fill `root` with the upload form and the live job list; `selected` the job shown. */
export function renderJobs(root, signal, selected) {
  const list = el("ul", { class: "jobs", id: "jobs" });
  const count = el("span", { class: "muted" });
  const live = {}; // job id -> stage -> "started" | "finished", from the events
  const following = new Set();
  let jobs = [];

  const draw = () => {
    list.replaceChildren(...jobs.map((job) => jobRow(job, selected, live)));
    if (!jobs.length) list.append(el("li", { class: "muted empty" }, "No jobs yet."));
  };
  const refresh = async () => {
    const page = await getJson("/jobs?limit=50", { signal });
    jobs = page.data;
    count.textContent = `${page.count} in all`;
    draw();
    jobs.filter((job) => !FINAL.includes(job.status)).forEach(follow);
  };
  const follow = async (job) => {
    if (following.has(job.id)) return;
    following.add(job.id);
    live[job.id] = {};
    try {
      for await (const event of jobEvents(job.id, signal)) {
        if (event.kind === "stage") live[job.id][event.stage] = event.state;
        const fresh = await getJson(`/jobs/${job.id}`, { signal });
        jobs = jobs.map((known) => (known.id === job.id ? fresh : known));
        draw();
      }
    } catch (error) {
      if (error.name !== "AbortError") throw error;
    } finally {
      following.delete(job.id);
    }
  };
  const onQueued = (job) => {
    location.hash = `#/jobs/${job.id}`;
  };

  root.append(
    uploadForm(onQueued),
    el("div", { class: "card" }, el("h2", {}, "Jobs ", count), list),
  );
  const poll = async () => {
    while (!signal.aborted) {
      await refresh().catch((error) => {
        if (error.name !== "AbortError") throw error;
      });
      await new Promise((resolve) => setTimeout(resolve, LIST_POLL_MS));
    }
  };
  poll();
}

