// The failures panel: the failed steps of the recent trials, counted by outcome.

import { csstLabel, el } from "./common.js";

export const isFailure = (step) => step.outcome !== "ok";

export function renderFailures(trials) {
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
