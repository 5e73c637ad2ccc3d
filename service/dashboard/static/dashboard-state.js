// What the dashboard's panels share: the attribution and matrix version the page shows, the
// policies whose trials it has seen (from the service's list, VOCABULARY.policies, and any
// other a trial names), whether polling waits for a key, and how a failed call is reported.

import { ApiError, VOCABULARY, explain, setLive, showBanner } from "./common.js";

export const shared = {
  attribution: "first_step",
  version: null,
  paused: false,
  policies: new Set(VOCABULARY.policies),
};

export function reportError(err) {
  if (err instanceof ApiError && err.status === 401) {
    shared.paused = true;
    setLive("paused: needs an API key");
    showBanner(explain(err));
    return;
  }
  setLive("service unreachable or failing; retrying");
  showBanner(explain(err));
}
