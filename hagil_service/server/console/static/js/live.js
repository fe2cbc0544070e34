// Live predict: the webcam through a StreamPredict session (tracking mode, smoothing, the
// hysteresis of hold_frames), the label, score or "unknown" drawn over the video. Each frame's
// capture-to-label time is kept in window.hagilLive.latencies (ms).
import * as api from "./api.js";
import { jpegFrame, sizeOverlay, startCamera } from "./camera.js";
import { drawHand } from "./hands.js";

const $ = (id) => document.getElementById(id);
let running = false;
let stream = null;
let ctx = null;
export const liveStats = { latencies: [], labels: [] };
window.hagilLive = liveStats;

function hands(out) {
  return (out.hands || []).map((h) => {
    const v = (h.landmarks && h.landmarks.values) || [];
    const pts = [];
    for (let i = 0; i + 2 < v.length; i += 3) pts.push([v[i], v[i + 1], v[i + 2]]);
    return { ...h, points: pts };
  });
}

async function loop(overlay) {
  const video = $("live-video");
  let start = performance.now();
  while (running) {
    let out;
    const frame = await jpegFrame(video);
    try {
      out = await stream.frame({ image: frame.data, timestampMs: String(Math.round(frame.capturedAt - start)) });
    } catch (err) {
      ctx.reportError(err);
      break;
    }
    const found = hands(out);
    overlay.clearRect(0, 0, overlay.canvas.width, overlay.canvas.height);
    let text = found.length ? "" : "no hand";
    let detail = out.error || "";
    for (const h of found) {
      drawHand(overlay, h.points, h.unknown ? "#fa3" : "#2c7");
      const label = h.unknown ? `unknown (closest: ${h.label})` : h.label;
      overlay.fillStyle = "#fff";
      overlay.font = "16px sans-serif";
      const [x, y] = h.points[0] || [0, 0];
      overlay.fillText(`${label} ${(h.score || 0).toFixed(2)}`, x * overlay.canvas.width, y * overlay.canvas.height + 18);
      text = text || label;
      detail = `score ${(h.score || 0).toFixed(2)}, known-ness ${(h.knownness || 0).toFixed(2)} ` +
        `(threshold ${(h.unknownThreshold || 0).toFixed(2)}), this frame: ${h.rawLabel || h.label}`;
    }
    const label = $("live-label");
    label.textContent = text;
    label.classList.toggle("unknown", found.some((h) => h.unknown));
    $("live-detail").textContent = detail;
    const ms = performance.now() - frame.capturedAt;  // capture -> label on the page
    liveStats.latencies.push(ms);
    liveStats.labels.push(text);
    if (liveStats.latencies.length > 1000) { liveStats.latencies.shift(); liveStats.labels.shift(); }
    const sorted = liveStats.latencies.slice().sort((a, b) => a - b);
    $("live-latency").textContent = `webcam to label: ${ms.toFixed(0)} ms (median ${sorted[Math.floor(sorted.length / 2)].toFixed(0)} ms of ${sorted.length})`;
  }
  running = false;
}

async function start() {
  if (running) return;
  await stop();
  try {
    await startCamera($("live-video"));
    stream = await new api.PredictStream().open({
      modelId: api.model(),
      holdFrames: Number($("live-hold").value) || 0,
      smoothingWindow: Number($("live-smooth").value) || 0,
      skipBadFrames: true,
    });
  } catch (err) {
    ctx.reportError(err);
    return;
  }
  running = true;
  loop(sizeOverlay($("live-overlay")));
}

async function stop() {
  running = false;
  if (stream) await stream.close();
  stream = null;
}

$("live-start").addEventListener("click", start);
$("live-stop").addEventListener("click", stop);
window.addEventListener("pagehide", () => { if (stream) stream.close(); });

export const livePage = {
  async show(context) {
    ctx = context;
    await start();
  },
  hide() { stop(); },
};
