// Evaluate: labelled images (a folder of class folders, or webcam frames with a typed label) are
// asked with Predict; the page draws the confusion matrix with an "unknown" column (a hand whose
// known-ness is under the threshold) and the known-ness histogram with the threshold.
import * as api from "./api.js";
import { jpegFrame, startCamera } from "./camera.js";

const $ = (id) => document.getElementById(id);
const BATCH = 8;
let results = [];  // {truth, label, unknown, knownness, threshold}
let ctx = null;
window.hagilEval = { results: () => results };

async function fileBase64(file) {
  return api.bytesToBase64(await file.arrayBuffer());
}

async function ask(truth, images) {
  const out = await api.call("Predict", { modelId: api.model(), images });
  const first = {};
  for (const h of out.hands || []) if (!(h.inputIndex in first)) first[h.inputIndex || 0] = h;
  images.forEach((_, i) => {
    const h = first[i];
    if (!h) results.push({ truth, label: null });
    else results.push({ truth, label: h.label, unknown: !!h.unknown, knownness: h.knownness || 0, threshold: h.unknownThreshold || 0 });
  });
}

async function evaluateFolder() {
  const files = [...$("eval-files").files].filter((f) => /\.(jpe?g|png|bmp|webp)$/i.test(f.name));
  if (!files.length) return ctx.report("pick a folder with one sub-folder of images per class");
  results = [];
  const byClass = {};
  for (const f of files) {
    const parts = (f.webkitRelativePath || f.name).split("/");
    const truth = parts.length >= 2 ? parts[parts.length - 2] : "?";
    (byClass[truth] = byClass[truth] || []).push(f);
  }
  let done = 0;
  for (const [truth, list] of Object.entries(byClass)) {
    for (let i = 0; i < list.length; i += BATCH) {
      const images = [];
      for (const f of list.slice(i, i + BATCH)) images.push({ data: await fileBase64(f), name: f.name });
      await ask(truth, images);
      done += images.length;
      $("eval-summary").textContent = `${done} of ${files.length} images asked`;
    }
  }
  await render();
}

async function captureFrames() {
  const truth = $("eval-label").value.trim();
  if (!truth) return ctx.report("type the true class of what the webcam shows");
  const video = $("eval-video");
  await startCamera(video);
  const images = [];
  for (let i = 0; i < 10; i++) {
    images.push({ data: (await jpegFrame(video)).data });
    await new Promise((resolve) => setTimeout(resolve, 100));
  }
  await ask(truth, images);
  await render();
}

async function render() {
  const classes = ((await api.call("ListClasses", { modelId: api.model() })).classes || []).map((c) => c.name);
  const truths = [...new Set(results.map((r) => r.truth))];
  const cols = [...classes, "unknown"];
  const table = $("eval-confusion");
  table.replaceChildren();
  const head = table.createTHead().insertRow();
  head.insertCell().textContent = "true \\ predicted";
  for (const c of cols) head.insertCell().textContent = c;
  head.insertCell().textContent = "no hand";
  const body = table.createTBody();
  let scored = 0;
  let correct = 0;
  for (const t of truths) {
    const row = body.insertRow();
    row.insertCell().textContent = t;
    const mine = results.filter((r) => r.truth === t);
    for (const c of cols) {
      const n = mine.filter((r) => r.label !== null && (c === "unknown" ? r.unknown : !r.unknown && r.label === c)).length;
      const td = row.insertCell();
      td.textContent = n || "";
      if (c === t) td.className = "diag";
      if (c === "unknown" && n) td.className = "unk";
    }
    row.insertCell().textContent = mine.filter((r) => r.label === null).length || "";
    const hands = mine.filter((r) => r.label !== null);
    scored += hands.length;
    correct += hands.filter((r) => !r.unknown && r.label === t).length;
  }
  const pct = scored ? ((100 * correct) / scored).toFixed(1) : "0";
  $("eval-summary").textContent = `${results.length} images, ${scored} hands: ${correct} right (${pct}%), ` +
    `${results.filter((r) => r.unknown).length} unknown`;
  histogram(results.filter((r) => r.label !== null));
}

function histogram(hands) {
  const canvas = $("eval-hist");
  const g = canvas.getContext("2d");
  g.clearRect(0, 0, canvas.width, canvas.height);
  if (!hands.length) return;
  const values = hands.map((r) => r.knownness);
  const thr = hands[0].threshold;
  let lo = Math.min(...values, thr);
  let hi = Math.max(...values, thr);
  if (hi - lo < 1e-6) { lo -= 1; hi += 1; }
  const bins = 30;
  const right = new Array(bins).fill(0);
  const wrong = new Array(bins).fill(0);
  const bin = (v) => Math.min(bins - 1, Math.floor(((v - lo) / (hi - lo)) * bins));
  for (const r of hands) (r.label === r.truth ? right : wrong)[bin(r.knownness)] += 1;
  const top = Math.max(1, ...right.map((v, i) => v + wrong[i]));
  const [w, h, pad] = [canvas.width, canvas.height, 20];
  const bw = (w - 2 * pad) / bins;
  for (let i = 0; i < bins; i++) {
    const hr = ((h - 2 * pad) * right[i]) / top;
    const hw = ((h - 2 * pad) * wrong[i]) / top;
    g.fillStyle = "#4a8";
    g.fillRect(pad + i * bw, h - pad - hr, bw - 1, hr);
    g.fillStyle = "#d64";
    g.fillRect(pad + i * bw, h - pad - hr - hw, bw - 1, hw);
  }
  const x = pad + ((thr - lo) / (hi - lo)) * (w - 2 * pad);
  g.strokeStyle = "#000";
  g.setLineDash([4, 3]);
  g.beginPath(); g.moveTo(x, pad / 2); g.lineTo(x, h - pad); g.stroke();
  g.setLineDash([]);
  g.fillStyle = "#000";
  g.font = "12px sans-serif";
  g.fillText(`threshold ${thr.toFixed(2)}: below = unknown`, Math.max(4, Math.min(x + 4, w - 240)), 14);
  g.fillText(`known-ness ${lo.toFixed(1)} .. ${hi.toFixed(1)}   green: closest class right, red: wrong`, pad, h - 4);
}

$("eval-run").addEventListener("click", () => evaluateFolder().catch((e) => ctx.reportError(e)));
$("eval-capture").addEventListener("click", () => captureFrames().catch((e) => ctx.reportError(e)));
$("eval-camera").addEventListener("click", () => startCamera($("eval-video")).catch((e) => ctx.reportError(e)));

export const evaluatePage = {
  async show(context) { ctx = context; },
};
