// The dashboard: the decision-matrix panel (dashboard-matrix.js), per-step statistics
// (dashboard-stats.js), the recent trials with their step images (dashboard-trials.js) and the
// failures (dashboard-failures.js); dashboard-state.js holds what they share.
// It polls the API every 2 s: the decision matrix's version (a cheap read of the running
// sums) and the recent trials; the history and statistics are fetched again only when the
// version moved, so an idle dashboard costs two small requests per poll.

import { apiJson, hideBanner, onKeyChange, setLive } from "./common.js";
import { renderFailures } from "./dashboard-failures.js";
import { initMatrixPanel, loadMatrix } from "./dashboard-matrix.js";
import { reportError, shared } from "./dashboard-state.js";
import { initStatsPanel, loadStats } from "./dashboard-stats.js";
import { forgetTrialCards, initTrialsPanel, renderTrials } from "./dashboard-trials.js";

const POLL_MS = 2000;
const TRIALS_SHOWN = 30;

async function poll() {
  if (!shared.paused) {
    try {
      const matrix = await apiJson(`/v1/decision-matrix?attribution=${shared.attribution}`);
      const trials = await apiJson(`/v1/trials?limit=${TRIALS_SHOWN}`);
      const known = shared.policies.size;
      renderTrials(trials);
      renderFailures(trials);
      if (matrix.version !== shared.version || shared.policies.size !== known) {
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

initMatrixPanel();
initStatsPanel();
initTrialsPanel();
onKeyChange(() => {
  shared.paused = false;
  shared.version = null;
  forgetTrialCards();
});

poll();
