// The dashboard: U_init and U as heatmaps over the matrix history (eq. 5), per-step ncov and
// IoU with 95 % bands per policy, the recent trials with their step images, and failures.
// It polls the API every 2 s: the decision matrix's version (a cheap read of the running
// sums) and the recent trials; the history and statistics are fetched again only when the
// version moved, so an idle dashboard costs two small requests per poll.

import {
  ApiError, DM_TYPES, TYPE_LABELS, apiImageUrl, apiJson, csstLabel, drawPair, el, explain,
  fmt, hideBanner, onKeyChange, setLive, showBanner, svg,
} from "./common.js";

const POLL_MS = 2000;
const TRIALS_SHOWN = 30;
const KNOWN_POLICIES = ["human", "sis", "sis-init", "sis-no-seams", "random"];
// The same colour for a policy whatever else is shown (docs/dashboard.md). A variant such as
// "sis+gt-seams" takes its base policy's colour unless the base is shown too; any other
// policy takes the spare ones in turn.
export const POLICY_COLOURS = {
  human: "#d9480f", sis: "#1864ab", "sis-init": "#2b8a3e", "sis-no-seams": "#862e9c", random: "#5c677d",
};
const SPARE_COLOURS = ["#c2255c", "#0b7285", "#e67700", "#364fc7"];
// Viridis: perceptually even. It spans the lowest to the highest score of the history (at
// least MIN_SPAN wide), so that 0.60 and 0.73 are far apart on it, and the span stays the
// same while the slider moves, so colours compare across versions.
const SCALE = [[68, 1, 84], [68, 57, 131], [49, 104, 142], [33, 145, 140], [53, 183, 121],
  [144, 215, 67], [253, 231, 37]];
const MIN_SPAN = 0.05;
// The order the service breaks score ties in (service/dmim/select.py): same-type crossings first.
const DEFAULT_ORDER = (() => {
  const cells = [];
  DM_TYPES.forEach((k, i) => DM_TYPES.slice(i).forEach((l) => cells.push(`${k}|${l}`)));
  const first = ["shoulder|shoulder", "bottom_hem|bottom_hem", "neck_point|neck_point"];
  return [...first, ...cells.filter((c) => !first.includes(c))];
})();
const ALPHA = 0.05;

const state = {
  attribution: "first_step",
  version: null,
  current: { all: null, human: null },
  history: { all: [], human: [] },
  position: 0,
  playing: null,
  paused: false,
  trialNodes: new Map(),
  images: new Map(),
  policies: new Set(KNOWN_POLICIES),
  trials: [],
  domain: [0, 1],
  series: [],
  overlay: false,
};

const slider = document.getElementById("version-slider");
const playButton = document.getElementById("play");

function colourOf(score) {
  const [lo, hi] = state.domain;
  const t = Math.min(1, Math.max(0, (score - lo) / (hi - lo))) * (SCALE.length - 1);
  const i = Math.min(SCALE.length - 2, Math.floor(t));
  const f = t - i;
  const rgb = SCALE[i].map((c, j) => Math.round(c + (SCALE[i + 1][j] - c) * f));
  return { fill: `rgb(${rgb.join(",")})`, dark: t < 3.3 };
}

function entryMap(entries) {
  return new Map(entries.map((e) => [`${e.k}|${e.l}`, e]));
}

/** The colour scale's span: the lowest and highest score over the whole history. */
function scoreDomain(lists) {
  const scores = lists.flat().filter((e) => e.trials > 0).map((e) => e.score);
  if (!scores.length) return [0, 1];
  let lo = Math.min(...scores), hi = Math.max(...scores);
  if (hi - lo < MIN_SPAN) {
    const mid = (lo + hi) / 2;
    lo = Math.max(0, mid - MIN_SPAN / 2);
    hi = lo + MIN_SPAN;
  }
  return [lo, hi];
}

/** The CSST the service would choose with every type among the candidates (select.py's rank). */
export function chosenCsst(entries) {
  const scored = entries.filter((e) => e.trials > 0);
  const rank = (key) => DEFAULT_ORDER.indexOf(key);
  if (!scored.length) return DEFAULT_ORDER[0];
  scored.sort((a, b) => b.score - a.score || b.trials - a.trials || rank(`${a.k}|${a.l}`) - rank(`${b.k}|${b.l}`));
  return `${scored[0].k}|${scored[0].l}`;
}

/** The 6×6 upper triangle; each cell carries its k, l, M_kl and u_kl for the reader (and tests). */
function renderHeatmap(container, entries, previous) {
  const byCell = entryMap(entries);
  const chosen = chosenCsst(entries);
  const before = previous ? entryMap(previous) : null;
  const table = el("table");
  const head = el("tr");
  head.appendChild(el("th"));
  DM_TYPES.forEach((t) => head.appendChild(el("th", { className: "col", scope: "col" }, TYPE_LABELS[t])));
  table.appendChild(head);
  DM_TYPES.forEach((k, i) => {
    const row = el("tr");
    row.appendChild(el("th", { className: "row", scope: "row" }, TYPE_LABELS[k]));
    DM_TYPES.forEach((l, j) => {
      if (j < i) {
        row.appendChild(el("td", { className: "lower" }));
        return;
      }
      const entry = byCell.get(`${k}|${l}`);
      const td = el("td", { "data-k": k, "data-l": l, title: `${TYPE_LABELS[k]} × ${TYPE_LABELS[l]}` });
      if (!entry) {
        td.className = "empty";
        td.dataset.trials = "0";
        td.appendChild(el("span", { className: "score" }, "—"));
        td.appendChild(el("span", { className: "count" }, "M 0"));
      } else {
        const colour = colourOf(entry.score);
        td.style.background = colour.fill;
        td.style.color = colour.dark ? "#fff" : "#1d2733";
        td.dataset.trials = String(entry.trials);
        td.dataset.score = String(entry.score);
        td.appendChild(el("span", { className: "score" }, fmt(entry.score)));
        td.appendChild(el("span", { className: "count" }, `M ${entry.trials}`));
        td.title += `: u = ${entry.score.toFixed(4)}, M = ${entry.trials}`;
      }
      if (`${k}|${l}` === chosen) {
        td.classList.add("chosen");
        td.dataset.chosen = "true";
        td.appendChild(el("span", { className: "chosen-mark", title: "the CSST the matrix picks now" }, "▲"));
        td.title += " — picked now when every seam type is in view";
      }
      if (before) {
        const old = before.get(`${k}|${l}`);
        if ((old ? old.trials : 0) !== (entry ? entry.trials : 0)) td.classList.add("changed");
      }
      row.appendChild(td);
    });
    table.appendChild(row);
  });
  container.replaceChildren(table);
}

function renderColourLegend() {
  const bar = el("div", { className: "colour-bar" });
  const [lo, hi] = state.domain;
  for (let i = 0; i <= 20; i++) {
    const swatch = el("span");
    swatch.style.background = colourOf(lo + (i / 20) * (hi - lo)).fill;
    bar.appendChild(swatch);
  }
  const ticks = el("div", { className: "colour-ticks" });
  [0, 0.25, 0.5, 0.75, 1].forEach((f) => ticks.appendChild(el("span", {}, (lo + f * (hi - lo)).toFixed(2))));
  const legend = document.getElementById("colour-legend");
  legend.replaceChildren(el("div", { className: "hint" }, "u_kl"), bar, ticks);
}

// --- the matrix and its history ---------------------------------------------------------------

async function loadMatrix() {
  const a = state.attribution;
  const [all, human, historyAll, historyHuman] = await Promise.all([
    apiJson(`/v1/decision-matrix?attribution=${a}`),
    apiJson(`/v1/decision-matrix?attribution=${a}&sources=human`),
    apiJson(`/v1/decision-matrix/history?attribution=${a}`),
    apiJson(`/v1/decision-matrix/history?attribution=${a}&sources=human`),
  ]);
  const atLatest = state.position >= state.history.all.length - 1;
  state.current = { all, human };
  state.history = { all: historyAll.versions, human: historyHuman.versions };
  state.version = all.version;
  state.domain = scoreDomain([all.entries, human.entries, ...historyAll.versions.map((v) => v.entries),
    ...historyHuman.versions.map((v) => v.entries)]);
  renderColourLegend();
  const last = Math.max(0, state.history.all.length - 1);
  slider.max = String(last);
  slider.disabled = state.history.all.length < 2;
  playButton.disabled = slider.disabled;
  if (atLatest || state.position > last) state.position = last;
  slider.value = String(state.position);
  showPosition();
}

/** Show the matrices at the slider's position; its last position is the live matrix. */
function showPosition() {
  const versions = state.history.all;
  const i = state.position;
  const latest = versions.length === 0 || i === versions.length - 1;
  const all = latest ? state.current.all.entries : versions[i].entries;
  const human = latest ? state.current.human.entries : state.history.human[i].entries;
  const prevAll = i > 0 ? versions[i - 1].entries : null;
  const prevHuman = i > 0 ? state.history.human[i - 1].entries : null;
  renderHeatmap(document.getElementById("heatmap-all"), all, prevAll);
  renderHeatmap(document.getElementById("heatmap-init"), human, prevHuman);
  describeChoice(all, human);
  const label = document.getElementById("version-label");
  if (versions.length === 0) {
    label.textContent = "no trial closed yet";
    return;
  }
  const v = versions[i];
  const when = new Date(v.created_at).toLocaleString();
  label.textContent = `version ${v.version} of ${versions[versions.length - 1].version}` +
    `${latest ? " (latest)" : ""} · ${when}` + (v.trial_id ? ` · trial ${v.trial_id.slice(0, 8)}` : "");
}

function describeChoice(all, human) {
  const line = document.getElementById("next-csst");
  const say = (entries) => {
    const key = chosenCsst(entries);
    const entry = entries.find((e) => `${e.k}|${e.l}` === key && e.trials > 0);
    const csst = csstLabel(key.split("|"));
    return entry ? `${csst} (u ${fmt(entry.score)}, M ${entry.trials})` : `${csst} (no counted trial: the default order)`;
  };
  line.replaceChildren(
    el("span", { className: "chosen-key" }, "▲ "),
    document.createTextNode(`Picked now — sis (U): ${say(all)}; sis-init (U_init): ${say(human)}.`),
  );
}

function stopPlaying() {
  clearInterval(state.playing);
  state.playing = null;
  playButton.textContent = "▶ Play";
}

function togglePlay() {
  if (state.playing) {
    stopPlaying();
    return;
  }
  const last = state.history.all.length - 1;
  if (state.position >= last) state.position = 0;
  // The whole history plays in about ten seconds, however long it is.
  const interval = Math.max(40, Math.min(500, 10000 / Math.max(1, last)));
  playButton.textContent = "❚❚ Pause";
  state.playing = setInterval(() => {
    state.position = Math.min(state.position + 1, state.history.all.length - 1);
    slider.value = String(state.position);
    showPosition();
    if (state.position >= state.history.all.length - 1) stopPlaying();
  }, interval);
}

// --- per-step statistics -----------------------------------------------------------------------

async function loadStats() {
  const series = [];
  for (const policy of [...state.policies].sort()) {
    const steps = await apiJson(`/v1/stats/steps?policy=${encodeURIComponent(policy)}`);
    if (steps.length) series.push({ policy, steps });
  }
  assignColours(series);
  state.series = series;
  const wins = await loadComparison(series);
  renderChart(document.getElementById("chart-ncov"), series, "ncov_mean", "ncov_ci95", wins);
  renderChart(document.getElementById("chart-iou"), series, "iou_mean", "iou_ci95", null);
  const legend = document.getElementById("stats-legend");
  legend.replaceChildren(...series.map((s) => {
    const item = el("span");
    const swatch = el("span", { className: "swatch" });
    swatch.style.background = s.colour;
    item.append(swatch, s.policy);
    return item;
  }));
  if (!series.length) legend.replaceChildren(el("span", { className: "hint" }, "no counted trial yet"));
  renderStatsTable(series);
}

/** Each series' colour: its policy's, its base policy's for a variant, else a spare one. */
export function assignColours(series) {
  const shown = new Set(series.map((s) => s.policy));
  let spare = 0;
  series.forEach((s) => {
    const base = s.policy.split("+")[0];
    s.colour = POLICY_COLOURS[s.policy] ||
      (base !== s.policy && !shown.has(base) && POLICY_COLOURS[base]) ||
      SPARE_COLOURS[spare++ % SPARE_COLOURS.length];
  });
}

/** A band's bound inside the metric's range [0, 1]: a t-interval of few trials runs past it. */
const clip01 = (v) => Math.min(1, Math.max(0, v));

function renderChart(container, series, meanKey, ciKey, wins) {
  const W = 430, H = 230, left = 40, right = 12, top = 14, bottom = 30;
  const steps = Math.max(5, ...series.flatMap((s) => s.steps.map((x) => x.step)));
  // The axis is the metric's range; a mean ncov above 1 (a garment spread wider than its
  // reference, eq. 7) raises it to the next quarter.
  const topMean = Math.max(1, ...series.flatMap((s) => s.steps.map((x) => x[meanKey] || 0)));
  const hi = Math.ceil(topMean * 4 - 1e-9) / 4;
  const x = (step) => left + ((step - 1) / Math.max(1, steps - 1)) * (W - left - right);
  const y = (v) => top + (1 - v / hi) * (H - top - bottom);
  const root = svg("svg", {
    viewBox: `0 0 ${W} ${H}`, role: "img", "data-y0": y(0), "data-y1": y(1),
  });
  for (let v = 0; v <= hi + 1e-9; v += 0.25) {
    svg("line", { x1: left, x2: W - right, y1: y(v), y2: y(v), class: "grid" }, root);
    svg("text", { x: left - 6, y: y(v) + 4, "text-anchor": "end" }, root).textContent = v.toFixed(2);
  }
  for (let s = 1; s <= steps; s++) {
    svg("text", { x: x(s), y: H - bottom + 16, "text-anchor": "middle" }, root).textContent = String(s);
  }
  svg("text", { x: (left + W - right) / 2, y: H - 2, "text-anchor": "middle" }, root).textContent = "episode step";
  svg("line", { x1: left, x2: left, y1: top, y2: H - bottom, class: "axis" }, root);
  svg("line", { x1: left, x2: W - right, y1: H - bottom, y2: H - bottom, class: "axis" }, root);
  for (const s of series) {
    const points = s.steps.filter((p) => p[meanKey] !== null);
    const band = points.filter((p) => p[ciKey]);
    if (band.length > 1) {
      const upper = band.map((p) => `${x(p.step)},${y(clip01(p[ciKey][1]))}`);
      const lower = band.slice().reverse().map((p) => `${x(p.step)},${y(clip01(p[ciKey][0]))}`);
      svg("polygon", {
        points: [...upper, ...lower].join(" "), fill: s.colour, "fill-opacity": 0.15, "data-policy": s.policy,
      }, root);
    }
    if (points.length > 1) {
      svg("polyline", {
        points: points.map((p) => `${x(p.step)},${y(p[meanKey])}`).join(" "),
        fill: "none", stroke: s.colour, "stroke-width": 2,
      }, root);
    }
    for (const p of points) {
      const dot = svg("circle", { cx: x(p.step), cy: y(p[meanKey]), r: 3, fill: s.colour }, root);
      const ci = p[ciKey] ? ` [${fmt(clip01(p[ciKey][0]))}, ${fmt(clip01(p[ciKey][1]))}]` : "";
      svg("title", {}, dot).textContent = `${s.policy}, step ${p.step}: ${fmt(p[meanKey])}${ci}`;
    }
  }
  // ★ over a step where one policy beats the other at p < 0.05, in the winner's colour
  for (const [step, win] of Object.entries(wins || {})) {
    const star = svg("text", {
      x: x(Number(step)), y: top - 2, "text-anchor": "middle", class: "win-star",
      "data-step": step, "data-policy": win.policy,
    }, root);
    star.style.fill = win.colour; // CSSOM, which the page's style-src 'self' allows
    star.textContent = "★";
    svg("title", {}, star).textContent = `step ${step}: ${win.policy} wins, p = ${fmtP(win.p)}`;
  }
  container.replaceChildren(root);
}

// --- which policy wins: Welch's test per step (GET /v1/stats/compare) --------------------------

export function fmtP(p) {
  if (p === null || p === undefined) return "—";
  return p < 0.001 ? "< 0.001" : p.toFixed(3);
}

function fillPolicySelect(select, policies, wanted) {
  const current = select.value;
  select.replaceChildren(...policies.map((p) => el("option", { value: p }, p)));
  select.value = policies.includes(current) ? current : wanted;
}

/** The pair compared by default: sis (or its variant) against the best-known baseline. */
function defaultPair(policies) {
  const robot = policies.filter((p) => p !== "human");
  const a = robot.find((p) => p === "sis") || robot.find((p) => p.startsWith("sis")) || policies[0];
  const baselines = ["random", "sis-no-seams", "sis-init", "human"];
  const b = baselines.find((p) => p !== a && policies.includes(p)) || policies.find((p) => p !== a);
  return [a, b];
}

async function loadComparison(series) {
  const policies = series.map((s) => s.policy);
  const selectA = document.getElementById("compare-a");
  const selectB = document.getElementById("compare-b");
  const table = document.getElementById("compare-table");
  const summary = document.getElementById("compare-summary");
  if (policies.length < 2) {
    selectA.replaceChildren();
    selectB.replaceChildren();
    table.replaceChildren();
    summary.textContent = "A comparison needs counted trials of two policies.";
    return null;
  }
  const [da, db] = defaultPair(policies);
  const previousB = selectB.value;
  fillPolicySelect(selectA, policies, da);
  const other = (p) => (p && p !== selectA.value ? p : policies.find((x) => x !== selectA.value));
  fillPolicySelect(selectB, [], "");
  fillPolicySelect(selectB, policies, other(policies.includes(previousB) ? previousB : db));
  if (selectB.value === selectA.value) selectB.value = other(null);
  const a = selectA.value, b = selectB.value;
  const q = (x, y) => `/v1/stats/compare?a=${encodeURIComponent(x)}&b=${encodeURIComponent(y)}`;
  const [ab, ba] = await Promise.all([apiJson(q(a, b)), apiJson(q(b, a))]);
  const colour = Object.fromEntries(series.map((s) => [s.policy, s.colour]));
  const wins = {};
  const head = el("tr");
  ["step", `${a} ncov (n)`, `${b} ncov (n)`, `p(${a} > ${b})`, `p(${b} > ${a})`, "winner"]
    .forEach((h) => head.appendChild(el("th", {}, h)));
  const rows = ab.map((row) => {
    const back = ba.find((r) => r.step === row.step) || {};
    const tr = el("tr", { "data-step": String(row.step) });
    tr.appendChild(el("td", {}, String(row.step)));
    tr.appendChild(el("td", {}, `${fmt(row.ncov_mean_a)} (${row.n_a})`));
    tr.appendChild(el("td", {}, `${fmt(row.ncov_mean_b)} (${row.n_b})`));
    tr.appendChild(el("td", { className: "p", "data-p": row.p_ncov ?? "" }, fmtP(row.p_ncov)));
    tr.appendChild(el("td", { className: "p", "data-p": back.p_ncov ?? "" }, fmtP(back.p_ncov)));
    let winner = null;
    if (row.p_ncov !== null && row.p_ncov < ALPHA) winner = { policy: a, p: row.p_ncov };
    else if (back.p_ncov !== null && back.p_ncov !== undefined && back.p_ncov < ALPHA) winner = { policy: b, p: back.p_ncov };
    const cell = el("td", { className: "winner" });
    if (winner) {
      winner.colour = colour[winner.policy];
      wins[row.step] = winner;
      const star = el("span", { className: "win-star" }, "★ ");
      star.style.color = winner.colour;
      cell.append(star, el("b", {}, winner.policy));
      cell.dataset.winner = winner.policy;
      tr.classList.add("won");
    } else {
      cell.textContent = row.p_ncov === null ? "too few trials" : "no clear winner";
      cell.dataset.winner = "";
    }
    tr.appendChild(cell);
    return tr;
  });
  table.replaceChildren(head, ...rows);
  const byWinner = {};
  for (const [step, w] of Object.entries(wins)) (byWinner[w.policy] ||= []).push(step);
  const parts = Object.entries(byWinner).map(([p, steps]) =>
    `${p} covers more at step${steps.length > 1 ? "s" : ""} ${steps.join(", ")}`);
  summary.replaceChildren(...(parts.length
    ? [el("b", {}, "★ "), document.createTextNode(`${parts.join("; ")} (Welch's t-test, p < ${ALPHA}).`)]
    : [document.createTextNode(`No step shows ${a} or ${b} better yet at p < ${ALPHA}: more trials are needed.`)]));
  return wins;
}

function renderStatsTable(series) {
  const table = document.getElementById("stats-table");
  const head = el("tr");
  ["policy", "n", ...[1, 2, 3, 4, 5].map((s) => `ncov ${s}`)].forEach((h) => head.appendChild(el("th", {}, h)));
  const rows = series.map((s) => {
    const tr = el("tr");
    tr.appendChild(el("td", {}, s.policy));
    tr.appendChild(el("td", {}, String(s.steps.length ? s.steps[0].n : 0)));
    for (let step = 1; step <= 5; step++) {
      const p = s.steps.find((x) => x.step === step);
      tr.appendChild(el("td", {}, p ? fmt(p.ncov_mean, 2) : "—"));
    }
    return tr;
  });
  table.replaceChildren(head, ...rows);
}

// --- recent trials and failures --------------------------------------------------------------

const isFailure = (step) => step.outcome !== "ok";

function fingerprint(trial) {
  return `${trial.status}|${trial.steps.length}|${trial.matrix_version}`;
}

async function imageUrl(trialId, manifest, kind) {
  const key = `${trialId}/${manifest.index}/${kind}/${manifest.updated_at}`;
  if (!state.images.has(key)) {
    const url = apiImageUrl(`/v1/trials/${trialId}/steps/${manifest.index}/images/${kind}`);
    url.catch(() => state.images.delete(key)); // so that the next poll fetches it again
    state.images.set(key, url);
  }
  return state.images.get(key);
}

function thumbTile(label) {
  const tile = el("button", { type: "button", className: "thumb", disabled: "" });
  tile.appendChild(el("span", { className: "none" }, label));
  return tile;
}

/**
 * The whole step image (never cropped: the viewBox is the image's and the tile takes its
 * aspect ratio) with the grasp pair in the image's pixel coordinates, and the seam-map,
 * when the step has one, as a layer over it that the overlay toggle shows.
 */
function drawStepImage(full, baseUrl, overlayUrl, step, kind) {
  const root = svg("svg", {
    viewBox: `0 0 ${full.width} ${full.height}`, preserveAspectRatio: "xMidYMid meet", "data-kind": kind,
  });
  svg("image", { href: baseUrl, x: 0, y: 0, width: full.width, height: full.height, class: "base" }, root);
  if (overlayUrl) {
    svg("image", {
      href: overlayUrl, x: 0, y: 0, width: full.width, height: full.height, class: "seam-overlay",
    }, root);
  }
  drawPair(root, step.left, step.right, Math.max(full.width, full.height) / 24);
  return root;
}

async function fillThumb(tile, trial, step, manifest) {
  const full = manifest.files.image;
  const base = await imageUrl(trial.id, manifest, "thumbnail");
  const overlay = manifest.files.seam_map_thumbnail
    ? await imageUrl(trial.id, manifest, "seam_map_thumbnail") : null;
  tile.style.aspectRatio = `${full.width} / ${full.height}`;
  tile.classList.toggle("has-seam-map", Boolean(overlay));
  tile.removeAttribute("disabled");
  tile.title = `trial ${trial.id.slice(0, 8)}, step ${step.index}: click to enlarge` +
    (overlay ? "" : " (no seam-map for this step)");
  tile.replaceChildren(drawStepImage(full, base, overlay, step, "thumbnail"));
  tile.onclick = () => openImage(trial, step, manifest).catch(reportError);
}

/** The step's full-resolution image in a dialog, with its seam-map overlay toggle. */
async function openImage(trial, step, manifest) {
  const dialog = document.getElementById("image-dialog");
  const toggle = document.getElementById("dialog-overlay");
  const stage = document.getElementById("image-dialog-stage");
  const full = manifest.files.image;
  document.getElementById("image-dialog-title").textContent =
    `${trial.policy} · trial ${trial.id.slice(0, 8)} · step ${step.index}`;
  document.getElementById("image-dialog-caption").textContent =
    `${full.width} × ${full.height} px · ${csstLabel(step.csst)} · ncov ${fmt(step.ncov)} · ` +
    "left point orange, right point blue" + (manifest.files.seam_map ? "" : " · no seam-map for this step");
  stage.replaceChildren(el("p", { className: "hint" }, "loading…"));
  toggle.disabled = !manifest.files.seam_map;
  toggle.checked = Boolean(manifest.files.seam_map) && state.overlay;
  stage.classList.toggle("overlay-on", toggle.checked);
  if (!dialog.open) dialog.showModal();
  const base = await imageUrl(trial.id, manifest, "image");
  const overlay = manifest.files.seam_map ? await imageUrl(trial.id, manifest, "seam_map") : null;
  stage.replaceChildren(drawStepImage(full, base, overlay, step, "image"));
}

function renderTrial(trial) {
  const failed = trial.steps.some(isFailure);
  const card = el("article", {
    className: `trial${failed ? " failed" : ""}${trial.status === "open" ? " open" : ""}`,
    "data-trial-id": trial.id,
  });
  const head = el("div", { className: "trial-head" });
  head.appendChild(el("span", { className: `badge ${trial.status === "open" ? "open" : failed ? "failure" : "ok"}` },
    trial.status === "open" ? "open" : failed ? "failed" : "closed"));
  head.appendChild(el("span", { className: `badge ${trial.source}` }, trial.source));
  head.appendChild(el("b", {}, trial.policy));
  head.appendChild(el("span", {}, `cell ${trial.cell}`));
  head.appendChild(el("span", { className: "id" }, trial.id.slice(0, 12)));
  head.appendChild(el("span", { className: "hint" }, new Date(trial.created_at).toLocaleString()));
  const ncovs = trial.steps.map((s) => s.ncov).filter((v) => v !== null);
  const r = ncovs.length ? ncovs.reduce((a, b) => a + b, 0) / ncovs.length : null;
  const note = trial.status === "closed" ? (trial.counted ? "counted" : "not counted") : "in progress";
  head.appendChild(el("span", { className: "r" }, `R ${fmt(r)} · ${note}`));
  card.appendChild(head);
  const steps = el("div", { className: "steps" });
  for (const step of trial.steps) {
    const box = el("div", { className: `step${isFailure(step) ? " failure" : ""}`, "data-step": String(step.index) });
    const thumbs = el("div", { className: "thumbs" });
    const image = thumbTile(step.padded ? "padded" : "no image");
    thumbs.append(image);
    box.appendChild(thumbs);
    const caption = el("div", { className: "caption" });
    caption.appendChild(el("b", {}, `step ${step.index} `));
    caption.appendChild(el("span", { className: `badge ${isFailure(step) ? "failure" : "ok"}` },
      step.padded ? "padded" : step.outcome.replace("_", " ")));
    caption.appendChild(el("br"));
    caption.appendChild(document.createTextNode(`${csstLabel(step.csst)} · ncov ${fmt(step.ncov)}`));
    box.appendChild(caption);
    box._tile = image;
    steps.appendChild(box);
  }
  card.appendChild(steps);
  return card;
}

async function loadImages(trial, card) {
  const manifests = await apiJson(`/v1/trials/${trial.id}/images`);
  for (const manifest of manifests) {
    const step = trial.steps.find((s) => s.index === manifest.index);
    const box = card.querySelector(`[data-step="${manifest.index}"]`);
    if (!step || !box) continue;
    if (manifest.files.thumbnail) await fillThumb(box._tile, trial, step, manifest);
  }
  card._imagesLoaded = true;
}

function renderTrials(trials) {
  state.trials = trials;
  const container = document.getElementById("trials");
  const onlyFailed = document.getElementById("only-failed").checked;
  const shown = trials.filter((t) => !onlyFailed || t.steps.some(isFailure));
  const nodes = [];
  for (const trial of shown) {
    state.policies.add(trial.policy);
    const known = state.trialNodes.get(trial.id);
    if (known && known.fp === fingerprint(trial)) {
      nodes.push(known.node);
      // An open trial's images may arrive after its step, and a failed fetch deserves
      // another try: look again on each poll until a closed trial's images are all in.
      if (trial.status === "open" || !known.node._imagesLoaded) {
        loadImages(trial, known.node).catch(reportError);
      }
      continue;
    }
    const node = renderTrial(trial);
    state.trialNodes.set(trial.id, { fp: fingerprint(trial), node });
    nodes.push(node);
    loadImages(trial, node).catch(reportError);
  }
  if (!nodes.length) {
    nodes.push(el("p", { className: "hint" }, onlyFailed ? "No failed trial among the recent ones." : "No trial yet."));
  }
  container.replaceChildren(...nodes);
  forgetOldTrials(new Set(trials.map((t) => t.id)));
  renderFailures(trials);
}

/** Free the cards and images of trials that left the list (the page stays open all day). */
function forgetOldTrials(shown) {
  for (const id of state.trialNodes.keys()) {
    if (!shown.has(id)) state.trialNodes.delete(id);
  }
  for (const [key, url] of state.images) {
    if (!shown.has(key.split("/")[0])) {
      url.then(URL.revokeObjectURL, () => {});
      state.images.delete(key);
    }
  }
}

function renderFailures(trials) {
  const failures = trials.flatMap((t) => t.steps.filter(isFailure).map((s) => ({ t, s })));
  const counts = {};
  failures.forEach(({ s }) => { counts[s.outcome] = (counts[s.outcome] || 0) + 1; });
  const parts = Object.entries(counts).map(([k, n]) => `${n} ${k.replace("_", " ")}`);
  document.getElementById("failure-summary").textContent = failures.length
    ? `${failures.length} failed step${failures.length > 1 ? "s" : ""} in the last ${trials.length} trials: ${parts.join(", ")}`
    : `no failure in the last ${trials.length} trials`;
  const list = document.getElementById("failure-list");
  list.replaceChildren(...failures.slice(0, 12).map(({ t, s }) => {
    const li = el("li");
    li.appendChild(el("span", { className: "badge failure" }, s.outcome.replace("_", " ")));
    li.appendChild(document.createTextNode(
      ` ${t.policy} · trial ${t.id.slice(0, 8)} · step ${s.index} · ${csstLabel(s.csst)} · ` +
      new Date(s.created_at).toLocaleTimeString()));
    return li;
  }));
}

// --- polling -------------------------------------------------------------------------------------

function reportError(err) {
  if (err instanceof ApiError && err.status === 401) {
    state.paused = true;
    setLive("paused: needs an API key");
    showBanner(explain(err));
    return;
  }
  setLive("service unreachable or failing; retrying");
  showBanner(explain(err));
}

async function poll() {
  if (!state.paused) {
    try {
      const matrix = await apiJson(`/v1/decision-matrix?attribution=${state.attribution}`);
      const trials = await apiJson(`/v1/trials?limit=${TRIALS_SHOWN}`);
      const known = state.policies.size;
      renderTrials(trials);
      if (matrix.version !== state.version || state.policies.size !== known) {
        await loadMatrix();
        await loadStats();
      }
      hideBanner();
      setLive(`live · matrix version ${matrix.version} · ${new Date().toLocaleTimeString()}`);
    } catch (err) {
      reportError(err);
    }
  }
  setTimeout(poll, POLL_MS);
}

slider.addEventListener("input", () => {
  stopPlaying();
  state.position = Number(slider.value);
  showPosition();
});
playButton.addEventListener("click", togglePlay);
document.getElementById("attribution").addEventListener("change", (event) => {
  state.attribution = event.target.value;
  state.version = null;
});
document.getElementById("only-failed").addEventListener("change", () => renderTrials(state.trials));
document.getElementById("overlay-all").addEventListener("change", (event) => {
  state.overlay = event.target.checked;
  document.getElementById("trials").classList.toggle("overlay-on", state.overlay);
});
document.getElementById("dialog-overlay").addEventListener("change", (event) => {
  document.getElementById("image-dialog-stage").classList.toggle("overlay-on", event.target.checked);
});
document.getElementById("image-dialog-close").addEventListener("click", () => {
  document.getElementById("image-dialog").close();
});
for (const id of ["compare-a", "compare-b"]) {
  document.getElementById(id).addEventListener("change", () => {
    loadComparison(state.series)
      .then((wins) => renderChart(document.getElementById("chart-ncov"), state.series, "ncov_mean", "ncov_ci95", wins))
      .catch(reportError);
  });
}
onKeyChange(() => {
  state.paused = false;
  state.version = null;
  state.trialNodes.clear();
});

renderColourLegend();
poll();
