// What both pages share: calls to the v1 API with the tab's X-API-Key, the key dialog,
// the error banner, and small SVG helpers. The key lives in sessionStorage only, so it
// is asked once per tab and forgotten when the tab closes.

// The service's words, embedded in each page as JSON (service/dashboard/router.py,
// vocabulary): the decision matrix's types, its default order, the policies.
export const VOCABULARY = JSON.parse(document.getElementById("sis-vocabulary").textContent);
export const DM_TYPES = VOCABULARY.dm_types;
export const DM_INDEX = Object.fromEntries(DM_TYPES.map((t, i) => [t, i]));
export const TYPE_LABELS = {
  shoulder: "shoulder",
  bottom_hem: "bottom hem",
  neck_point: "neck point",
  solid: "solid",
  dotted: "dotted",
  neckline: "neckline",
  inward: "inward",
};
// The seam-map colours of service/sfem/seam_map.py, so a drawn candidate looks like the seam-map.
export const SEAM_COLOURS = {
  solid: "rgb(255,0,0)",
  dotted: "rgb(0,200,0)",
  inward: "rgb(0,96,255)",
  neckline: "rgb(230,200,0)",
  shoulder: "rgb(255,0,255)",
  bottom_hem: "rgb(0,200,200)",
  neck_point: "rgb(255,140,0)",
};
const KEY_STORAGE = "sis-api-key";
const SVG_NS = "http://www.w3.org/2000/svg";

export class ApiError extends Error {
  constructor(status, title, detail) {
    super(detail || title);
    this.status = status;
    this.title = title;
    this.detail = detail;
  }
}

export function apiKey() {
  return sessionStorage.getItem(KEY_STORAGE) || "";
}

let keyListeners = [];

/** Calls ``fn`` after the person enters a new key (the page reloads its data). */
export function onKeyChange(fn) {
  keyListeners.push(fn);
}

/**
 * fetch() on the API with the key header. Returns the Response when ok; otherwise throws
 * an ApiError carrying the problem+json's title and detail. A 401 opens the key dialog.
 */
export async function api(path, { method = "GET", json, form } = {}) {
  const headers = {};
  const key = apiKey();
  if (key) headers["X-API-Key"] = key;
  let body;
  if (json !== undefined) {
    headers["Content-Type"] = "application/json";
    body = JSON.stringify(json);
  } else if (form !== undefined) {
    body = form;
  }
  let response;
  try {
    response = await fetch(path, { method, headers, body });
  } catch (err) {
    throw new ApiError(0, "Service unreachable", `the service did not answer (${err.message})`);
  }
  if (response.ok) return response;
  let title = response.statusText;
  let detail = "";
  try {
    const problem = await response.json();
    title = problem.title || title;
    detail = problem.detail || "";
  } catch {
    // not problem+json (a proxy's page): the status line says enough
  }
  if (response.status === 401) {
    askForKey(key ? "The key in this tab is not valid." : "This service needs an API key.");
  }
  throw new ApiError(response.status, title, detail);
}

export async function apiJson(path, options) {
  return (await api(path, options)).json();
}

/** A blob: URL of an image the API serves (an <img src> could not send the key). */
export async function apiImageUrl(path) {
  const blob = await (await api(path)).blob();
  return URL.createObjectURL(blob);
}

/** The sentence a person reads for a refused call. */
export function explain(err) {
  if (!(err instanceof ApiError)) return String(err);
  if (err.status === 401) return `Not authorised: ${err.detail || err.title}. Enter a valid API key.`;
  if (err.status === 403) {
    return `Forbidden: ${err.detail || err.title}. Recording needs a robot or admin key.`;
  }
  if (err.status === 0) return `${err.title}: ${err.detail}`;
  return `${err.title} (${err.status})${err.detail ? ": " + err.detail : ""}`;
}

export function showBanner(text, kind = "error") {
  const banner = document.getElementById("banner");
  banner.textContent = text;
  banner.className = kind === "error" ? "banner" : "banner info";
  banner.hidden = false;
}

export function hideBanner() {
  document.getElementById("banner").hidden = true;
}

export function setLive(text) {
  document.getElementById("live").textContent = text;
}

function askForKey(reason) {
  const dialog = document.getElementById("key-dialog");
  if (dialog.open) return;
  document.getElementById("key-reason").textContent =
    `${reason} It is kept in this browser tab only.`;
  document.getElementById("key-input").value = "";
  dialog.showModal();
}

function setupKeyDialog() {
  const dialog = document.getElementById("key-dialog");
  const input = document.getElementById("key-input");
  document.getElementById("key-button").addEventListener("click", () => {
    askForKey(apiKey() ? "Change the API key of this tab." : "Enter the API key of this service.");
  });
  document.getElementById("key-cancel").addEventListener("click", () => dialog.close());
  document.getElementById("key-forget").addEventListener("click", () => {
    sessionStorage.removeItem(KEY_STORAGE);
    dialog.close();
    keyListeners.forEach((fn) => fn());
  });
  document.getElementById("key-form").addEventListener("submit", (event) => {
    event.preventDefault();
    const key = input.value.trim();
    if (key.length < 8) {
      input.setCustomValidity("API keys have at least 8 characters");
      input.reportValidity();
      return;
    }
    input.setCustomValidity("");
    sessionStorage.setItem(KEY_STORAGE, key);
    dialog.close();
    hideBanner();
    keyListeners.forEach((fn) => fn());
  });
}

export function svg(tag, attrs = {}, parent = null) {
  const el = document.createElementNS(SVG_NS, tag);
  for (const [name, value] of Object.entries(attrs)) el.setAttribute(name, value);
  if (parent) parent.appendChild(el);
  return el;
}

export function el(tag, attrs = {}, text = null) {
  const node = document.createElement(tag);
  for (const [name, value] of Object.entries(attrs)) {
    if (name === "className") node.className = value;
    else node.setAttribute(name, value);
  }
  if (text !== null) node.textContent = text;
  return node;
}

export function fmt(value, digits = 3) {
  return value === null || value === undefined ? "—" : Number(value).toFixed(digits);
}

export function csstLabel(csst) {
  return csst ? `${TYPE_LABELS[csst[0]]} × ${TYPE_LABELS[csst[1]]}` : "—";
}

/** The CSST of two types in the API's canonical order (earlier matrix type first). */
export function canonicalCsst(a, b) {
  const ka = a === "inward" ? "dotted" : a;
  const kb = b === "inward" ? "dotted" : b;
  return DM_INDEX[ka] <= DM_INDEX[kb] ? [ka, kb] : [kb, ka];
}

/** Draw the chosen grasp pair (left, right points) on an SVG whose viewBox is the image's. */
export function drawPair(parent, left, right, radius) {
  if (!left || !right) return;
  svg("line", {
    x1: left.x, y1: left.y, x2: right.x, y2: right.y,
    stroke: "#ffffff", "stroke-width": radius * 0.6, "stroke-dasharray": `${radius} ${radius * 0.6}`,
  }, parent);
  for (const [p, colour, name] of [[left, "#d9480f", "L"], [right, "#1864ab", "R"]]) {
    svg("circle", {
      cx: p.x, cy: p.y, r: radius, fill: colour, stroke: "#fff", "stroke-width": radius * 0.35,
      class: `grasp-${name}`,
    }, parent);
  }
}

setupKeyDialog();
