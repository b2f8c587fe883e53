// Small helpers to build the page from data (text is always set as text, never as HTML).

const READ_ONLY = new Set(["list", "form"]); // properties that only their attribute sets

/** An element `tag` with `props` (class, dataset, on* handlers, other properties) and
 * `children` (elements, strings, or null to skip). */
export function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(props)) {
    if (value === undefined || value === null) continue;
    if (name === "class") node.className = value;
    else if (name === "dataset") Object.assign(node.dataset, value);
    else if (name.startsWith("on")) node.addEventListener(name.slice(2), value);
    else if (name in node && !READ_ONLY.has(name)) node[name] = value;
    else node.setAttribute(name, value);
  }
  node.append(...children.flat(Infinity).filter((child) => child !== null && child !== undefined));
  return node;
}

export const fixed = (value, digits = 3) =>
  value === null || value === undefined ? "–" : Number(value).toFixed(digits);

export const vector = (values, digits = 3) => values.map((v) => fixed(v, digits)).join(", ");

export const milliseconds = (ms) =>
  ms === undefined ? "" : ms >= 1000 ? `${(ms / 1000).toFixed(1)} s` : `${Math.round(ms)} ms`;

export const when = (stamp) =>
  stamp ? new Date(stamp).toLocaleString([], { dateStyle: "short", timeStyle: "medium" }) : "–";

export const statusBadge = (status) => el("span", { class: `badge ${status}` }, status);

export const FINAL = ["succeeded", "failed", "cancelled"];
export const STAGES = ["read_scan", "units", "predetect", "perception", "sampling", "result"];
