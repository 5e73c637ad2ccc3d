// The decision-matrix panel: U_init and U as heatmaps over the matrix history (eq. 5), a
// slider and a play button over its versions, and the CSST each matrix picks now.

import { DM_TYPES, TYPE_LABELS, VOCABULARY, apiJson, csstLabel, el, fmt } from "./common.js";
import { shared } from "./dashboard-state.js";

// Viridis: perceptually even. It spans the lowest to the highest score of the history (at
// least MIN_SPAN wide), so that 0.60 and 0.73 are far apart on it, and the span stays the
// same while the slider moves, so colours compare across versions.
const SCALE = [[68, 1, 84], [68, 57, 131], [49, 104, 142], [33, 145, 140], [53, 183, 121],
  [144, 215, 67], [253, 231, 37]];
const MIN_SPAN = 0.05;
// The order the service breaks score ties in (VOCABULARY.default_order, service/dmim/select.py):
// same-type crossings first.
const DEFAULT_ORDER = VOCABULARY.default_order.map(([k, l]) => `${k}|${l}`);

const matrix = {
  current: { all: null, human: null },
  history: { all: [], human: [] },
  position: 0,
  playing: null,
  domain: [0, 1],
};

const slider = document.getElementById("version-slider");
const playButton = document.getElementById("play");

function colourOf(score) {
  const [lo, hi] = matrix.domain;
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
  const [lo, hi] = matrix.domain;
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

export async function loadMatrix() {
  const a = shared.attribution;
  const [all, human, historyAll, historyHuman] = await Promise.all([
    apiJson(`/v1/decision-matrix?attribution=${a}`),
    apiJson(`/v1/decision-matrix?attribution=${a}&sources=human`),
    apiJson(`/v1/decision-matrix/history?attribution=${a}`),
    apiJson(`/v1/decision-matrix/history?attribution=${a}&sources=human`),
  ]);
  const atLatest = matrix.position >= matrix.history.all.length - 1;
  matrix.current = { all, human };
  matrix.history = { all: historyAll.versions, human: historyHuman.versions };
  shared.version = all.version;
  matrix.domain = scoreDomain([all.entries, human.entries, ...historyAll.versions.map((v) => v.entries),
    ...historyHuman.versions.map((v) => v.entries)]);
  renderColourLegend();
  const last = Math.max(0, matrix.history.all.length - 1);
  slider.max = String(last);
  slider.disabled = matrix.history.all.length < 2;
  playButton.disabled = slider.disabled;
  if (atLatest || matrix.position > last) matrix.position = last;
  slider.value = String(matrix.position);
  showPosition();
}

/** Show the matrices at the slider's position; its last position is the live matrix. */
function showPosition() {
  const versions = matrix.history.all;
  const i = matrix.position;
  const latest = versions.length === 0 || i === versions.length - 1;
  const all = latest ? matrix.current.all.entries : versions[i].entries;
  const human = latest ? matrix.current.human.entries : matrix.history.human[i].entries;
  const prevAll = i > 0 ? versions[i - 1].entries : null;
  const prevHuman = i > 0 ? matrix.history.human[i - 1].entries : null;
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
  clearInterval(matrix.playing);
  matrix.playing = null;
  playButton.textContent = "▶ Play";
}

function togglePlay() {
  if (matrix.playing) {
    stopPlaying();
    return;
  }
  const last = matrix.history.all.length - 1;
  if (matrix.position >= last) matrix.position = 0;
  // The whole history plays in about ten seconds, however long it is.
  const interval = Math.max(40, Math.min(500, 10000 / Math.max(1, last)));
  playButton.textContent = "❚❚ Pause";
  matrix.playing = setInterval(() => {
    matrix.position = Math.min(matrix.position + 1, matrix.history.all.length - 1);
    slider.value = String(matrix.position);
    showPosition();
    if (matrix.position >= matrix.history.all.length - 1) stopPlaying();
  }, interval);
}

/** The panel's controls: the slider, play and the attribution. */
export function initMatrixPanel() {
  slider.addEventListener("input", () => {
    stopPlaying();
    matrix.position = Number(slider.value);
    showPosition();
  });
  playButton.addEventListener("click", togglePlay);
  document.getElementById("attribution").addEventListener("change", (event) => {
    shared.attribution = event.target.value;
    shared.version = null;
  });
  renderColourLegend();
}
