// The console: asks for an API key when the server wants one, then shows the jobs (upload,
// list) and, at #/jobs/<id>, one job. Nothing of a job is drawn before the API accepts us.
import { ApiError, apiKey, getJson, KeyRefused } from "./api.js";
import { el } from "./dom.js";
import { renderJob } from "./job.js";
import { renderJobs } from "./jobs.js";

const main = document.getElementById("main");
const connection = document.getElementById("connection");
const forgetKey = document.getElementById("forget-key");
let running = null; // the AbortController of what the current view streams and polls

function stopView() {
  running?.abort();
  running = new AbortController();
  return running.signal;
}

function keyForm(message) {
  stopView();
  main.replaceChildren();
  document.body.dataset.view = "key";
  connection.textContent = "locked";
  const input = el("input", {
    type: "password",
    id: "api-key",
    autocomplete: "current-password",
    placeholder: "API key",
    required: true,
    minLength: 16,
  });
  const submit = (event) => {
    event.preventDefault();
    apiKey.set(input.value);
    show();
  };
  main.append(
    el(
      "form",
      { class: "card key-form", id: "key-form", onsubmit: submit },
      el("h2", {}, "This console needs an API key"),
      el("p", { class: "muted" }, message),
      el("label", { for: "api-key" }, "API key"),
      input,
      el("button", { type: "submit" }, "Unlock"),
    ),
  );
  input.focus();
}

async function show() {
  const signal = stopView();
  try {
    await getJson("/jobs?limit=1", { signal }); // is the key (or no key) accepted?
  } catch (error) {
    if (error instanceof KeyRefused) return keyForm(error.detail);
    if (error.name === "AbortError") return;
    main.replaceChildren(el("p", { class: "error" }, `The sequencer does not answer: ${error.message}`));
    return;
  }
  forgetKey.hidden = !apiKey.get();
  connection.textContent = "connected";
  const jobId = location.hash.match(/^#\/jobs\/([0-9a-f]{32})$/)?.[1];
  document.body.dataset.view = jobId ? "job" : "jobs";
  const detail = el("section", { class: "detail", id: "detail" });
  const sidebar = el("section", { class: "sidebar", id: "sidebar" });
  main.replaceChildren(sidebar, detail);
  renderJobs(sidebar, signal, jobId);
  if (jobId) {
    renderJob(detail, jobId, signal).catch((error) => {
      if (!(error instanceof ApiError) || error instanceof KeyRefused) throw error;
      detail.replaceChildren(el("p", { class: "error" }, error.detail));
    });
  }
  else detail.append(el("p", { class: "muted placeholder" }, "Pick a job, or upload a scan."));
}

// a key refused later (revoked, or forgotten elsewhere) locks the page again
window.addEventListener("unhandledrejection", (event) => {
  if (event.reason instanceof KeyRefused) {
    event.preventDefault();
    keyForm(event.reason.detail);
  }
});
forgetKey.addEventListener("click", () => {
  apiKey.forget();
  show();
});
window.addEventListener("hashchange", show);
show();
