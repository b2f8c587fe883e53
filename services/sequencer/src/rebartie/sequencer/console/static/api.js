// The job API from the browser. The operator's API key is kept for this tab only
// (sessionStorage) and sent as a bearer token; the page itself holds no secret.

const KEY_NAME = "rebartie.api-key";

/** A refusal of the API: its HTTP status and the one-line `detail` it gave. */
export class ApiError extends Error {
  constructor(status, detail) {
    super(`${status}: ${detail}`);
    this.status = status;
    this.detail = detail;
  }
}

/** 401: no key, or a wrong one. */
export class KeyRefused extends ApiError {}

export const apiKey = {
  get: () => sessionStorage.getItem(KEY_NAME),
  set: (key) => sessionStorage.setItem(KEY_NAME, key.trim()),
  forget: () => sessionStorage.removeItem(KEY_NAME),
};

async function detailOf(response) {
  try {
    const body = await response.json();
    return typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  } catch {
    return response.statusText;
  }
}

/** `fetch` of an API path with the key; ApiError (KeyRefused for 401) unless 2xx. */
export async function call(path, options = {}) {
  const headers = new Headers(options.headers || {});
  const key = apiKey.get();
  if (key) headers.set("Authorization", `Bearer ${key}`);
  const response = await fetch(path, { ...options, headers });
  if (response.ok) return response;
  const detail = await detailOf(response);
  throw new (response.status === 401 ? KeyRefused : ApiError)(response.status, detail);
}

export const getJson = async (path, options) => (await call(path, options)).json();

export const putJson = (path, body) =>
  getJson(path, {
    method: "PUT",
    headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body),
  });

/** The server-sent events of a job (`fetch`, since EventSource cannot send the key),
 * each parsed from its `data:` line, until the stream ends or `signal` aborts. */
export async function* jobEvents(jobId, signal) {
  const response = await call(`/jobs/${jobId}/events`, { signal });
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { done, value } = await reader.read();
    if (done) return;
    buffer += value;
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      const data = block
        .split("\n")
        .filter((line) => line.startsWith("data:"))
        .map((line) => line.slice(5).trim())
        .join("\n");
      if (data) yield JSON.parse(data);
    }
  }
}

/** Save the body of an API path as a file named `filename`. */
export async function download(path, filename) {
  const blob = await (await call(path)).blob();
  const link = Object.assign(document.createElement("a"), {
    href: URL.createObjectURL(blob),
    download: filename,
  });
  document.body.append(link);
  link.click();
  link.remove();
  setTimeout(() => URL.revokeObjectURL(link.href), 10_000);
}
