// The demonstration page: a person at the cell records a source=human trial step by step,
// the paper's initialisation of the decision matrix (U_init, Sec. IV-B-2 and V-B-2). For each
// step: an image of the crumpled shirt, the detector's candidates drawn on it when one is
// installed, two clicked grasp points with their seam types (the CSST), and the ncov measured
// after the fling (POST /v1/coverage with a registered garment) or typed in.

import {
  ApiError, DM_TYPES, SEAM_COLOURS, TYPE_LABELS, VOCABULARY, api, apiImageUrl, apiJson,
  canonicalCsst, csstLabel, el, explain, onKeyChange, setLive, svg,
} from "./common.js";

const MAX_STEPS = 5;
const RECENT_TRIALS = 6;
const RECENT_IMAGES = 12;

const state = {
  image: null, // {blob, name, url, width, height}
  candidates: null, // {segments, crossings} from the detector, or null
  points: [null, null], // {x, y}
  trial: null, // {id, next}
  afterImage: null,
};

const $ = (id) => document.getElementById(id);
const typeSelects = [$("point-a-type"), $("point-b-type")];

function message(text, kind = "") {
  const line = $("demo-message");
  line.textContent = text;
  line.className = `status-line ${kind}`;
}

function fillTypeSelects() {
  for (const select of typeSelects) {
    select.replaceChildren(...DM_TYPES.map((t) => el("option", { value: t }, TYPE_LABELS[t])));
    select.addEventListener("change", updateCsst);
  }
}

// --- the image and its candidates ----------------------------------------------------------------

async function useImage(blob, name) {
  if (state.image) URL.revokeObjectURL(state.image.url);
  const url = URL.createObjectURL(blob);
  const size = await new Promise((resolve, reject) => {
    const probe = new Image();
    probe.onload = () => resolve({ width: probe.naturalWidth, height: probe.naturalHeight });
    probe.onerror = () => reject(new Error(`${name} is not an image the browser can show`));
    probe.src = url;
  });
  state.image = { blob, name, url, ...size };
  state.candidates = null;
  state.points = [null, null];
  drawStage();
  updateCsst();
  await detect();
}

async function detect() {
  const status = $("detector-status");
  status.className = "status-line";
  status.textContent = "Looking for seams...";
  const form = new FormData();
  form.append("image", state.image.blob, state.image.name);
  try {
    const found = await apiJson("/v1/seams", { method: "POST", form });
    state.candidates = { segments: found.segments, crossings: found.crossings };
    status.textContent = `Detector: ${found.segments.length} seam segments, ${found.crossings.length} ` +
      "crossings. A click near one takes its type.";
  } catch (err) {
    state.candidates = null;
    status.className = "status-line error";
    status.textContent = detectorTrouble(err);
  }
  drawStage();
}

/** What the person at the cell reads when the seams cannot be shown (never the API's wording). */
function detectorTrouble(err) {
  const then = " Click the two points you grasp and choose each one's seam type from its list.";
  if (err instanceof ApiError) {
    if (err.status === 503) return "This service has no seam detector installed, so no seams are drawn." + then;
    if (err.status === 401 || err.status === 403) {
      return "This key may not run the seam detector (a robot or admin key can)." + then;
    }
    if (err.status === 413) return "The image is too large for this service; use a smaller photograph.";
    if (err.status === 415 || err.status === 422) {
      return "The service could not read this image as a colour PNG or JPEG photograph; choose another.";
    }
    if (err.status === 0) return "The service does not answer; check that it is running." + then;
  }
  return "The seams could not be found on this image." + then;
}

function drawStage() {
  const stage = $("stage");
  if (!state.image) return;
  const { width, height, url } = state.image;
  stage.classList.remove("empty");
  const root = svg("svg", { id: "stage-svg", viewBox: `0 0 ${width} ${height}`, "data-width": width, "data-height": height });
  svg("image", { href: url, x: 0, y: 0, width, height }, root);
  const line = Math.max(2, Math.max(width, height) / 300);
  if (state.candidates) {
    const layer = svg("g", { class: "candidates" }, root);
    for (const s of state.candidates.segments) {
      svg("line", {
        x1: s.x1, y1: s.y1, x2: s.x2, y2: s.y2, stroke: SEAM_COLOURS[s.type] || "#fff",
        "stroke-width": line * 1.5, "stroke-linecap": "round",
      }, layer);
    }
    for (const c of state.candidates.crossings) {
      const w = Math.max(c.w, line * 8), h = Math.max(c.h, line * 8);
      svg("rect", {
        x: c.x - w / 2, y: c.y - h / 2, width: w, height: h, fill: "none",
        stroke: SEAM_COLOURS[c.type] || "#fff", "stroke-width": line,
      }, layer);
    }
  }
  const r = Math.max(width, height) / 70;
  state.points.forEach((p, i) => {
    if (!p) return;
    const g = svg("g", { class: `point point-${"ab"[i]}` }, root);
    svg("circle", { cx: p.x, cy: p.y, r, fill: i ? "#1864ab" : "#d9480f", stroke: "#fff", "stroke-width": r / 3 }, g);
    svg("text", {
      x: p.x, y: p.y + r * 0.4, "text-anchor": "middle", "font-size": r * 1.1, fill: "#fff", "font-weight": 700,
    }, g).textContent = "AB"[i];
  });
  if (state.points[0] && state.points[1]) {
    const [a, b] = state.points;
    svg("line", {
      x1: a.x, y1: a.y, x2: b.x, y2: b.y, stroke: "#fff", "stroke-width": line, "stroke-dasharray": `${line * 4} ${line * 3}`,
    }, root);
  }
  root.addEventListener("click", onStageClick);
  stage.replaceChildren(root);
}

/** The nearest candidate within reach of a click: its decision-matrix type and snapped point. */
function nearestCandidate(x, y) {
  if (!state.candidates) return null;
  const reach = Math.max(state.image.width, state.image.height) / 30;
  let best = null;
  const consider = (type, px, py) => {
    const d = Math.hypot(px - x, py - y);
    if (d <= reach && (!best || d < best.d)) best = { type, x: px, y: py, d };
  };
  for (const c of state.candidates.crossings) consider(c.type, c.x, c.y);
  for (const s of state.candidates.segments) {
    const dx = s.x2 - s.x1, dy = s.y2 - s.y1;
    const t = Math.max(0, Math.min(1, ((x - s.x1) * dx + (y - s.y1) * dy) / (dx * dx + dy * dy || 1)));
    consider(s.type === "inward" ? "dotted" : s.type, s.x1 + t * dx, s.y1 + t * dy);
  }
  return best;
}

function onStageClick(event) {
  const root = event.currentTarget;
  const ctm = root.getScreenCTM().inverse();
  const p = new DOMPoint(event.clientX, event.clientY).matrixTransform(ctm);
  const x = Math.round(Math.min(state.image.width, Math.max(0, p.x)) * 10) / 10;
  const y = Math.round(Math.min(state.image.height, Math.max(0, p.y)) * 10) / 10;
  let slot = state.points[0] ? (state.points[1] ? null : 1) : 0;
  if (slot === null) {
    // both set: the click moves the nearer one
    const [a, b] = state.points;
    slot = Math.hypot(a.x - x, a.y - y) <= Math.hypot(b.x - x, b.y - y) ? 0 : 1;
  }
  const snap = nearestCandidate(x, y);
  state.points[slot] = snap ? { x: snap.x, y: snap.y } : { x, y };
  if (snap) typeSelects[slot].value = snap.type;
  drawStage();
  updateCsst();
}

function updateCsst() {
  ["a", "b"].forEach((name, i) => {
    const p = state.points[i];
    $(`point-${name}-xy`).textContent = p ? `(${p.x.toFixed(0)}, ${p.y.toFixed(0)}) px` : "not set";
  });
  const ready = state.points[0] && state.points[1];
  $("csst").textContent = ready
    ? `CSST: ${csstLabel(canonicalCsst(typeSelects[0].value, typeSelects[1].value))}`
    : "CSST: — (click two points)";
}

// --- coverage ----------------------------------------------------------------------------------

async function loadGarments() {
  const select = $("garment");
  try {
    const garments = await apiJson("/v1/garments");
    if (!garments.length) return;
    // A name registered more than once (different reference images) shows its date too.
    const named = {};
    garments.forEach((g) => { named[g.name] = (named[g.name] || 0) + 1; });
    const label = (g) => `${g.name} (${g.category})` +
      (named[g.name] > 1 ? ` · registered ${new Date(g.created_at).toLocaleString()}` : "");
    select.replaceChildren(
      el("option", { value: "" }, "none (type the ncov)"),
      ...garments.map((g) => el("option", { value: g.id }, label(g))),
    );
  } catch (err) {
    select.replaceChildren(el("option", { value: "" }, "garments unavailable"));
    select.title = explain(err);
  }
  updateMeasure();
}

function updateMeasure() {
  $("measure").disabled = !($("garment").value && state.afterImage);
}

async function measure() {
  const form = new FormData();
  form.append("image", state.afterImage, state.afterImage.name || "after.png");
  form.append("garment_id", $("garment").value);
  const cell = $("cell").value.trim();
  if (cell) form.append("cell", cell);
  try {
    const result = await apiJson("/v1/coverage", { method: "POST", form });
    $("ncov").value = result.ncov === null ? "" : result.ncov.toFixed(4);
    $("iou").value = result.iou === null ? "" : result.iou.toFixed(4);
    message(`Measured: ncov ${result.ncov?.toFixed(3)}, IoU ${result.iou?.toFixed(3)}.`, "ok");
  } catch (err) {
    message(`Could not measure: ${explain(err)}`, "error");
  }
}

// --- recording ----------------------------------------------------------------------------------

function stepBody(index) {
  const [a, b] = state.points;
  const types = [typeSelects[0].value, typeSelects[1].value];
  // The API's left is the point with the smaller x.
  const [left, right] = a.x <= b.x ? [a, b] : [b, a];
  const outcome = $("outcome").value;
  const body = { index, csst: canonicalCsst(types[0], types[1]), left, right, outcome };
  const ncov = $("ncov").value.trim();
  const iou = $("iou").value.trim();
  if (ncov !== "") body.ncov = Number(ncov);
  if (iou !== "") body.iou = Number(iou);
  body.extra = { recorded_with: "dashboard demonstration", point_types: a.x <= b.x ? types : types.reverse() };
  return body;
}

function problems() {
  if (!state.image) return "choose an image first";
  if (!state.points[0] || !state.points[1]) return "click two grasp points on the image";
  const ncov = $("ncov").value.trim();
  if ($("outcome").value === "ok") {
    if (ncov === "") return "enter or measure the ncov after the fling";
    const value = Number(ncov);
    if (!Number.isFinite(value) || value < 0 || value > 1.5) return "ncov must be a number between 0 and 1.5";
  }
  const iou = $("iou").value.trim();
  if (iou !== "" && !(Number(iou) >= 0 && Number(iou) <= 1)) return "IoU must be between 0 and 1";
  if (!$("cell").value.trim()) return "name the cell";
  return null;
}

async function record(event) {
  event.preventDefault();
  const problem = problems();
  if (problem) {
    message(`Not recorded: ${problem}.`, "error");
    return;
  }
  $("record").disabled = true;
  try {
    if (!state.trial) {
      const garment = $("garment").value;
      const body = { source: "human", policy: VOCABULARY.demonstration_policy, cell: $("cell").value.trim(), max_steps: MAX_STEPS };
      if (garment) body.garment_id = garment;
      const created = await apiJson("/v1/trials", { method: "POST", json: body });
      state.trial = { id: created.id, next: 1 };
    }
    const index = state.trial.next;
    await api(`/v1/trials/${state.trial.id}/steps`, { method: "POST", json: stepBody(index) });
    const form = new FormData();
    form.append("image", state.image.blob, state.image.name);
    if (state.candidates) {
      const seamMap = await (await api("/v1/seams?format=png", { method: "POST", form })).blob();
      form.append("seam_map", seamMap, "seam_map.png");
    }
    await api(`/v1/trials/${state.trial.id}/steps/${index}/images`, { method: "POST", form });
    state.trial.next = index + 1;
    message(`Step ${index} recorded in trial ${state.trial.id.slice(0, 8)}.`, "ok");
    const after = state.afterImage;
    clearStepInputs();
    if (state.trial.next > MAX_STEPS) {
      await closeTrial();
    } else if (after) {
      await useImage(after, after.name || "after.png");
    }
  } catch (err) {
    message(`Not recorded: ${explain(err)}`, "error");
  } finally {
    $("record").disabled = false;
    updateTrialStatus();
  }
}

async function closeTrial() {
  if (!state.trial) return;
  const flattened = $("flattened").checked;
  try {
    const closed = await apiJson(`/v1/trials/${state.trial.id}/close`, {
      method: "POST", json: { flattened_early: flattened && state.trial.next <= MAX_STEPS },
    });
    message(`Trial ${state.trial.id.slice(0, 8)} closed: decision matrix version ${closed.matrix_version}, ` +
      `${closed.counted ? "counted in U_init" : "not counted (a failure, or no step)"}.`, "ok");
    state.trial = null;
    $("flattened").checked = false;
  } catch (err) {
    message(`Not closed: ${explain(err)}`, "error");
  }
  updateTrialStatus();
}

/** After a recorded step: its points, result and after-image belong to it, not to the next. */
function clearStepInputs() {
  state.afterImage = null;
  state.points = [null, null];
  $("after-file").value = "";
  $("ncov").value = "";
  $("iou").value = "";
  $("outcome").value = "ok";
  drawStage();
  updateCsst();
  updateMeasure();
}

function updateTrialStatus() {
  const status = $("trial-status");
  if (state.trial) {
    status.textContent = `Trial ${state.trial.id.slice(0, 8)} open: ${state.trial.next - 1} of at most ${MAX_STEPS} steps recorded.`;
  } else {
    status.textContent = "No trial open: recording a step starts one (source human, policy human, 5 steps at most).";
  }
  $("record").textContent = `Record step ${state.trial ? state.trial.next : 1}`;
  $("close-trial").disabled = !state.trial;
}

// --- recent camera images ----------------------------------------------------------------------

async function loadRecentImages() {
  const strip = $("recent-images");
  try {
    const trials = await apiJson(`/v1/trials?limit=${RECENT_TRIALS}`);
    const buttons = [];
    for (const trial of trials) {
      for (const manifest of await apiJson(`/v1/trials/${trial.id}/images`)) {
        if (buttons.length >= RECENT_IMAGES) break;
        const base = `/v1/trials/${trial.id}/steps/${manifest.index}/images`;
        const button = el("button", { type: "button", title: `trial ${trial.id.slice(0, 8)}, step ${manifest.index}` });
        button.appendChild(el("img", { src: await apiImageUrl(`${base}/thumbnail`), alt: "" }));
        button.addEventListener("click", async () => {
          const blob = await (await api(`${base}/image`)).blob();
          await useImage(blob, `trial-${trial.id.slice(0, 8)}-step-${manifest.index}`);
        });
        buttons.push(button);
      }
    }
    strip.replaceChildren(...(buttons.length ? [el("p", { className: "hint" }, "Or pick a recent camera image:"), ...buttons] : []));
  } catch (err) {
    strip.replaceChildren(el("span", { className: "hint" }, `Recent images unavailable: ${explain(err)}`));
  }
}

// --- wiring ----------------------------------------------------------------------------------------

$("image-file").addEventListener("change", async (event) => {
  const file = event.target.files[0];
  if (!file) return;
  try {
    await useImage(file, file.name);
  } catch (err) {
    message(String(err.message || err), "error");
  }
});
$("after-file").addEventListener("change", (event) => {
  state.afterImage = event.target.files[0] || null;
  updateMeasure();
});
$("garment").addEventListener("change", updateMeasure);
$("measure").addEventListener("click", measure);
$("clear-points").addEventListener("click", () => {
  state.points = [null, null];
  drawStage();
  updateCsst();
});
$("demo-form").addEventListener("submit", record);
$("close-trial").addEventListener("click", closeTrial);
onKeyChange(() => {
  loadGarments();
  loadRecentImages();
});

fillTypeSelects();
updateCsst();
updateTrialStatus();
setLive("demonstration");
loadGarments();
loadRecentImages();
