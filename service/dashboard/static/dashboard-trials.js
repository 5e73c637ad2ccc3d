// The recent-trials panel: each trial's steps with their whole step images, the grasp pair
// drawn on them, a seam-map overlay, and a dialog that enlarges a step image.

import { apiImageUrl, apiJson, csstLabel, drawPair, el, fmt, svg } from "./common.js";
import { isFailure } from "./dashboard-failures.js";
import { reportError, shared } from "./dashboard-state.js";

const view = {
  trialNodes: new Map(),
  images: new Map(),
  trials: [],
  overlay: false,
};

function fingerprint(trial) {
  return `${trial.status}|${trial.steps.length}|${trial.matrix_version}`;
}

async function imageUrl(trialId, manifest, kind) {
  const key = `${trialId}/${manifest.index}/${kind}/${manifest.updated_at}`;
  if (!view.images.has(key)) {
    const url = apiImageUrl(`/v1/trials/${trialId}/steps/${manifest.index}/images/${kind}`);
    url.catch(() => view.images.delete(key)); // so that the next poll fetches it again
    view.images.set(key, url);
  }
  return view.images.get(key);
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
  toggle.checked = Boolean(manifest.files.seam_map) && view.overlay;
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

export function renderTrials(trials) {
  view.trials = trials;
  const container = document.getElementById("trials");
  const onlyFailed = document.getElementById("only-failed").checked;
  const shown = trials.filter((t) => !onlyFailed || t.steps.some(isFailure));
  const nodes = [];
  for (const trial of shown) {
    shared.policies.add(trial.policy);
    const known = view.trialNodes.get(trial.id);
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
    view.trialNodes.set(trial.id, { fp: fingerprint(trial), node });
    nodes.push(node);
    loadImages(trial, node).catch(reportError);
  }
  if (!nodes.length) {
    nodes.push(el("p", { className: "hint" }, onlyFailed ? "No failed trial among the recent ones." : "No trial yet."));
  }
  container.replaceChildren(...nodes);
  forgetOldTrials(new Set(trials.map((t) => t.id)));
}

/** Free the cards and images of trials that left the list (the page stays open all day). */
function forgetOldTrials(shown) {
  for (const id of view.trialNodes.keys()) {
    if (!shown.has(id)) view.trialNodes.delete(id);
  }
  for (const [key, url] of view.images) {
    if (!shown.has(key.split("/")[0])) {
      url.then(URL.revokeObjectURL, () => {});
      view.images.delete(key);
    }
  }
}

/** Forget the rendered cards (a new key: the next poll renders them again). */
export function forgetTrialCards() {
  view.trialNodes.clear();
}

/** The panel's controls: only failed trials, the seam-map overlay, the image dialog. */
export function initTrialsPanel() {
  document.getElementById("only-failed").addEventListener("change", () => renderTrials(view.trials));
  document.getElementById("overlay-all").addEventListener("change", (event) => {
    view.overlay = event.target.checked;
    document.getElementById("trials").classList.toggle("overlay-on", view.overlay);
  });
  document.getElementById("dialog-overlay").addEventListener("change", (event) => {
    document.getElementById("image-dialog-stage").classList.toggle("overlay-on", event.target.checked);
  });
  document.getElementById("image-dialog-close").addEventListener("click", () => {
    document.getElementById("image-dialog").close();
  });
}
