// The statistics panel: per-step ncov and IoU with 95 % bands per policy, a table of the
// means, and which of two policies wins at each step (Welch's test, GET /v1/stats/compare).

import { apiJson, el, fmt, svg } from "./common.js";
import { reportError, shared } from "./dashboard-state.js";

// The same colour for a policy whatever else is shown (docs/dashboard.md). A variant such as
// "sis+gt-seams" takes its base policy's colour unless the base is shown too; any other
// policy takes the spare ones in turn.
export const POLICY_COLOURS = {
  human: "#d9480f", sis: "#1864ab", "sis-init": "#2b8a3e", "sis-no-seams": "#862e9c", random: "#5c677d",
};
const SPARE_COLOURS = ["#c2255c", "#0b7285", "#e67700", "#364fc7"];
const ALPHA = 0.05;

const stats = { series: [] };

export async function loadStats() {
  const series = [];
  for (const policy of [...shared.policies].sort()) {
    const steps = await apiJson(`/v1/stats/steps?policy=${encodeURIComponent(policy)}`);
    if (steps.length) series.push({ policy, steps });
  }
  assignColours(series);
  stats.series = series;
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

/** The panel's controls: the two policies compared. */
export function initStatsPanel() {
  for (const id of ["compare-a", "compare-b"]) {
    document.getElementById(id).addEventListener("change", () => {
      loadComparison(stats.series)
        .then((wins) => renderChart(document.getElementById("chart-ncov"), stats.series, "ncov_mean", "ncov_ci95", wins))
        .catch(reportError);
    });
  }
}
