// Teach: the webcam at the page's frame rate; each frame goes to DetectHands and its landmarks are
// drawn over the video. "Hold to record" keeps frames with one hand in a new pose (as
// `hagil client teach --camera`), "teach" warns first when the current version takes the kept hands
// for an existing class, then streams AddClass. The job id is kept in sessionStorage, so a reload
// in the middle of a job follows it with GetJob.
import * as api from "./api.js";
import { jpegFrame, sizeOverlay, startCamera } from "./camera.js";
import { FrameSelector, drawHand, handsOf } from "./hands.js";

const JOB_KEY = "hagil.teach.job";
const MIN_FRAMES = 5;
const CONFUSABLE_SHARE = 0.3;  // teaching.confusable_share's default
const $ = (id) => document.getElementById(id);
const selector = new FrameSelector();
let running = false;
let recording = false;
let ctx = null;
export const teachStats = { frames: 0, startedAt: 0, recordMs: 0 };
window.hagilTeach = teachStats;

function setRecording(on) {
  recording = on;
  $("teach-hold").classList.toggle("recording", on);
}

async function loop(overlay) {
  const video = $("teach-video");
  let last = performance.now();
  while (running) {
    let hands = [];
    try {
      const frame = await jpegFrame(video);
      const out = await api.call("DetectHands", { modelId: api.model(), images: [{ data: frame.data }] });
      hands = handsOf({ dims: 3, values: (out.hands || []).flatMap((h) => h.landmarks.values) });
    } catch (err) {
      ctx.reportError(err);
      running = false;
      break;
    }
    overlay.clearRect(0, 0, overlay.canvas.width, overlay.canvas.height);
    for (const h of hands) drawHand(overlay, h, recording ? "#f44" : "#2c7");
    if (recording && !selector.full && selector.offer(hands)) $("teach-kept").textContent = selector.summary();
    else if (recording) $("teach-kept").textContent = selector.summary();
    teachStats.frames += 1;
    const now = performance.now();
    $("teach-fps").textContent = `${(1000 / Math.max(now - last, 1)).toFixed(1)} frames/s`;
    last = now;
  }
}

function progressText(p) {
  const stage = p.stage || "";
  if (stage === "QUEUED") return `queued (${p.queuePosition || 0} ahead)`;
  if (stage === "TRAINING" && p.epochs) return `training: epoch ${p.epoch} of ${p.epochs}`;
  return stage.toLowerCase() + (p.message ? ": " + p.message : "");
}

function committed(version) {
  const confusable = (version.confusable || []).map((c) => `${c.newClass} looks like ${c.existing} ` +
    `(${Math.round(100 * c.share)}%, ${c.when})`);
  $("teach-result").textContent = `committed version ${version.version}: ${(version.classNames || []).join(", ")}` +
    (confusable.length ? ` (${confusable.join("; ")})` : "");
  $("teach-result").dataset.version = version.version;
}

async function confusableWarning(landmarks) {
  let classes;
  try {
    classes = await api.call("ListClasses", { modelId: api.model() });
  } catch (err) {
    if (err.status === 404 || err.status === 400) return "";  // a new model: nothing to confuse
    throw err;
  }
  if (!(classes.classes || []).length) return "";
  const out = await api.call("Predict", { modelId: api.model(), landmarks });
  const n = (out.hands || []).length;
  const counts = {};
  for (const h of out.hands || []) if (!h.unknown) counts[h.label] = (counts[h.label] || 0) + 1;
  return Object.entries(counts)
    .filter(([, c]) => c / n >= CONFUSABLE_SHARE)
    .map(([label, c]) => `looks like ${label} (${Math.round((100 * c) / n)}% of the kept hands)`)
    .join("; ");
}

async function teach() {
  const name = $("teach-name").value.trim();
  const landmarks = selector.landmarks();
  const t0 = performance.now();
  const body = { modelId: api.model(), classes: [{ name, landmarks }], note: "taught from the web console" };
  $("teach-result").textContent = "";
  $("teach-result").dataset.version = "";
  try {
    const last = await api.stream("AddClass", body, (p) => {
      if (p.jobId) sessionStorage.setItem(JOB_KEY, JSON.stringify({ jobId: p.jobId, modelId: api.model(), name }));
      $("teach-progress").textContent = progressText(p);
      $("teach-progress").dataset.stage = p.stage || "";
      if (p.stage === "COMMITTED") committed(p.version);
    });
    sessionStorage.removeItem(JOB_KEY);
    teachStats.lastJobMs = performance.now() - t0;
    if (last && last.stage === "COMMITTED") {
      selector.clear();
      $("teach-kept").textContent = "0 kept";
      ctx.report(`taught ${name}`, true);
    }
  } catch (err) {
    if (!(err instanceof api.ApiError)) {  // the connection broke (a reload, a network hiccup): follow the job
      setTimeout(follow, 500);
      return;
    }
    sessionStorage.removeItem(JOB_KEY);
    $("teach-progress").textContent = "failed";
    ctx.reportError(err);
  }
}

async function submit() {
  const name = $("teach-name").value.trim();
  if (!name) return ctx.report("name the gesture first");
  if (selector.kept.length < MIN_FRAMES) {
    return ctx.report(`only ${selector.kept.length} frames kept; hold to record at least ${MIN_FRAMES}`);
  }
  try {
    const warning = await confusableWarning(selector.landmarks());
    if (warning) {
      $("teach-warning").textContent = `${name} ${warning}: teach it anyway?`;
      $("teach-warning").hidden = false;
      $("teach-confirm").hidden = false;
      return;
    }
  } catch (err) {
    return ctx.reportError(err);
  }
  await teach();
}

// After a reload: follow the job the tab started (GetJob) until it ends.
async function follow() {
  const saved = sessionStorage.getItem(JOB_KEY);
  if (!saved) return;
  const job = JSON.parse(saved);
  $("teach-name").value = job.name || "";
  for (;;) {
    let info;
    try {
      info = await api.call("GetJob", { modelId: job.modelId, jobId: job.jobId });
    } catch (err) {
      ctx.reportError(err);
      return;
    }
    const state = info.state || "QUEUED";
    $("teach-progress").textContent = `job ${job.jobId} (${job.name}): ${state.toLowerCase()}` +
      (info.reason ? ": " + info.reason : "");
    $("teach-progress").dataset.stage = state;
    if (!["QUEUED", "RUNNING"].includes(state)) {
      sessionStorage.removeItem(JOB_KEY);
      if (state === "COMMITTED") committed(await api.call("GetVersion", { modelId: job.modelId, version: info.version }));
      return;
    }
    await new Promise((resolve) => setTimeout(resolve, 400));
  }
}

function bind() {
  const hold = $("teach-hold");
  hold.addEventListener("pointerdown", () => setRecording(true));
  for (const ev of ["pointerup", "pointerleave", "pointercancel"]) hold.addEventListener(ev, () => setRecording(false));
  hold.addEventListener("keydown", (e) => { if (e.key === " ") setRecording(true); });
  hold.addEventListener("keyup", (e) => { if (e.key === " ") setRecording(false); });
  $("teach-clear").addEventListener("click", () => { selector.clear(); $("teach-kept").textContent = "0 kept"; });
  $("teach-submit").addEventListener("click", submit);
  $("teach-confirm").addEventListener("click", () => {
    $("teach-warning").hidden = true;
    $("teach-confirm").hidden = true;
    teach();
  });
}
bind();

export const teachPage = {
  async show(context) {
    ctx = context;
    follow();
    await startCamera($("teach-video"));
    const overlay = sizeOverlay($("teach-overlay"));
    if (!running) {
      running = true;
      teachStats.startedAt = performance.now();
      loop(overlay);
    }
  },
  hide() { running = false; setRecording(false); },
};
