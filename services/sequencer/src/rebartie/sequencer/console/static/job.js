// One job: its status and stages (live), the 3D view, the plan's summary, the ordered
// nodes with their flags and the operator's review, and the downloads.
import { ApiError, call, download, getJson, jobEvents, putJson } from "./api.js";
import { el, FINAL, fixed, milliseconds, STAGES, statusBadge, vector, when } from "./dom.js";

const PLAN_FORMATS = [
  ["json", "JSON"],
  ["csv", "CSV"],
  ["mcap", "MCAP (ROS 2)"],
];

function summary(job, decisions) {
  const result = job.result;
  if (!result) {
    return job.error
      ? el("div", { class: "card error-card", id: "job-error" }, el("h3", {}, job.error.code), el("p", {}, job.error.message))
      : el("p", { class: "muted" }, `The plan comes when the job has run (${job.status}).`);
  }
  const flagged = result.nodes.filter((n) => n.needs_review);
  const decided = Object.values(decisions.nodes);
  const skipped = decided.filter((d) => d.action === "skip").length;
  const approved = decided.filter((d) => d.action === "approve").length;
  const open = flagged.filter((n) => !decisions.nodes[n.index]).length;
  const facts = [
    ["Nodes", result.nodes.length],
    ["To tie", result.nodes.length - skipped],
    ["Flagged", flagged.length],
    ["Approved", approved],
    ["Skipped", skipped],
    ["Still to review", open],
    ["Frame", result.frame_id],
    ["Path", `${fixed(result.path_length_m, 2)} m`],
    ["Scan", `${result.scan_points} points${result.units ? `, read in ${result.units.unit}` : ""}`],
    ["Took", milliseconds(job.timings.stages_ms.total)],
  ];
  return el(
    "dl",
    { class: "summary", id: "plan-summary" },
    facts.map(([name, value]) => [el("dt", {}, name), el("dd", { class: name === "Still to review" && open ? "flag" : "" }, String(value))]),
  );
}

function decisionControl(node, decision, onChange) {
  const choices = [["tie", "Tie"], ["skip", "Skip"]];
  if (node.needs_review) choices.push(["approve", "Approve"]);
  const select = el(
    "select",
    { class: "decision", name: `decision-${node.index}`, dataset: { node: node.index }, "aria-label": `decision for node ${node.index}` },
    choices.map(([value, label]) => el("option", { value, selected: (decision?.action || "tie") === value }, label)),
  );
  const note = el("input", { class: "note", placeholder: "note", maxLength: 500, value: decision?.note || "", "aria-label": `note for node ${node.index}` });
  select.addEventListener("change", () => onChange(node.index, select.value, note.value));
  note.addEventListener("change", () => onChange(node.index, select.value, note.value));
  return [select, note];
}

function nodeTable(result, decisions, onChange) {
  const head = ["#", "center (m)", "tying position (m)", "quat xyzw", "conf.", "clear. (mm)", "review", "decision"];
  const rows = result.nodes.map((node) => {
    const decision = decisions.nodes[node.index];
    const [select, note] = decisionControl(node, decision, onChange);
    const reasons = node.needs_review ? node.review_reasons.join("; ") || "needs review" : "";
    const extra = [...node.flags, node.collides ? "gun collides" : null].filter(Boolean).join("; ");
    return el(
      "tr",
      { dataset: { node: node.index }, class: [node.needs_review ? "flagged" : "", decision ? decision.action : ""].join(" ") },
      el("td", { "data-label": "#" }, String(node.index)),
      el("td", { "data-label": "center" }, vector(node.center)),
      el("td", { "data-label": "position" }, vector(node.pose.position)),
      el("td", { "data-label": "quat" }, vector(node.pose.quat_xyzw)),
      el("td", { "data-label": "confidence" }, fixed(node.confidence, 2)),
      el("td", { "data-label": "clearance" }, node.clearance_m === null ? "–" : fixed(node.clearance_m * 1000, 1)),
      el("td", { "data-label": "review", class: "reasons" }, reasons ? el("span", { class: "flag" }, reasons) : "–", extra ? el("small", {}, ` ${extra}`) : null),
      el("td", { "data-label": "decision", class: "decide" }, select, note),
    );
  });
  return el(
    "div",
    { class: "table-wrap" },
    el("table", { class: "nodes", id: "nodes" }, el("thead", {}, el("tr", {}, head.map((h) => el("th", {}, h)))), el("tbody", {}, rows)),
  );
}

function downloads(job) {
  const format = el("select", { id: "plan-format", "aria-label": "plan format" }, PLAN_FORMATS.map(([v, l]) => el("option", { value: v }, l)));
  const plan = el("button", {
    id: "download-plan",
    disabled: job.status !== "succeeded",
    onclick: () => download(`/jobs/${job.id}/plan?format=${format.value}`, `${job.id}-plan.${format.value}`),
  }, "Download plan");
  const recording = el("button", {
    id: "download-recording",
    class: "secondary",
    disabled: !FINAL.includes(job.status),
    onclick: () => download(`/jobs/${job.id}/recording`, `${job.id}.rrd`),
  }, "Recording (.rrd)");
  const cancel = FINAL.includes(job.status)
    ? null
    : el("button", { id: "cancel-job", class: "danger", onclick: () => call(`/jobs/${job.id}/cancel`, { method: "POST" }) }, "Cancel");
  return el("div", { class: "downloads" }, format, plan, recording, cancel);
}

function stageList(job, live) {
  const stages = { ...live };
  for (const [stage, ms] of Object.entries(job.timings.stages_ms)) if (stage !== "total") stages[stage] = ms;
  const rank = (stage) => (STAGES.includes(stage) ? STAGES.indexOf(stage) : STAGES.length);
  return el(
    "ol",
    { class: "stage-list", id: "stages" },
    Object.entries(stages).sort(([a], [b]) => rank(a) - rank(b)).map(([stage, value]) =>
      el("li", { class: typeof value === "number" ? "done" : value }, stage, el("span", { class: "muted" }, typeof value === "number" ? milliseconds(value) : value)),
    ),
  );
}

/** Fill `root` with job `jobId`, kept live until it ends (or `signal` aborts). */
export async function renderJob(root, jobId, signal) {
  let job = await getJson(`/jobs/${jobId}`, { signal });
  let decisions = job.status === "succeeded" ? await getJson(`/jobs/${jobId}/decisions`, { signal }) : { nodes: {} };
  let pending = structuredClone(decisions.nodes); // the review as edited, saved on demand
  const live = {};
  const viewer = el("iframe", {
    class: "viewer",
    id: "viewer",
    title: "3D view of the job (Rerun)",
    src: `/console/viewer.html?job=${jobId}${FINAL.includes(job.status) ? "" : "&live=1"}`,
  });
  const head = el("div");
  const body = el("div");
  const saveMessage = el("span", { class: "form-message", id: "review-message", role: "status" });

  const onChange = (index, action, note) => {
    if (action === "tie") delete pending[index];
    else pending[index] = { action, note };
    saveMessage.textContent = "Unsaved changes";
    saveMessage.className = "form-message flag";
  };
  const save = async () => {
    try {
      decisions = await putJson(`/jobs/${jobId}/decisions`, { nodes: pending });
      pending = structuredClone(decisions.nodes);
      saveMessage.textContent = `Review saved ${when(decisions.updated_at)}`;
      saveMessage.className = "form-message ok";
      // the recording now holds the review layer: load it again
      viewer.src = `/console/viewer.html?job=${jobId}&review=${encodeURIComponent(decisions.updated_at)}`;
      draw();
    } catch (error) {
      if (!(error instanceof ApiError) || error.status === 401) throw error;
      saveMessage.textContent = `Refused: ${error.detail}`;
      saveMessage.className = "form-message error";
    }
  };
  const draw = () => {
    head.replaceChildren(
      el("a", { class: "back", href: "#/" }, "← Jobs"),
      el("h2", {}, job.scan.name || job.id, " ", statusBadge(job.status)),
      el("p", { class: "muted ids" }, `job ${job.id} · ${job.scan.points} points · created ${when(job.created_at)}`),
      downloads(job),
      stageList(job, live),
    );
    const review = job.result
      ? el(
          "div",
          { class: "card" },
          el("div", { class: "review-head" }, el("h3", {}, "Nodes in tying order"), el("button", { id: "save-review", onclick: save }, "Save review"), saveMessage),
          nodeTable(job.result, { nodes: pending }, onChange),
        )
      : null;
    body.replaceChildren(el("div", { class: "card" }, el("h3", {}, "Plan"), summary(job, decisions)), review);
  };

  draw();
  root.replaceChildren(el("div", { class: "job", id: "job", dataset: { status: job.status } }, head, el("div", { class: "viewer-wrap" }, viewer), body));
  if (FINAL.includes(job.status)) return;
  try {
    for await (const event of jobEvents(jobId, signal)) {
      if (event.kind === "stage") live[event.stage] = event.state;
      job = await getJson(`/jobs/${jobId}`, { signal });
      if (event.kind === "status" && event.status === "succeeded") decisions = await getJson(`/jobs/${jobId}/decisions`, { signal });
      root.querySelector("#job").dataset.status = job.status;
      draw();
    }
  } catch (error) {
    if (error.name !== "AbortError") throw error;
  }
}
