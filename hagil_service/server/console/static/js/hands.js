// Hands: drawing the 21 MediaPipe landmarks as a skeleton, and the frame selection of
// `hagil client teach --camera` (hagil_client/teaching.py): one hand, a pose new enough.

export const CONNECTIONS = [
  [0, 1], [1, 2], [2, 3], [3, 4], [0, 5], [5, 6], [6, 7], [7, 8], [5, 9], [9, 10], [10, 11], [11, 12],
  [9, 13], [13, 14], [14, 15], [15, 16], [13, 17], [0, 17], [17, 18], [18, 19], [19, 20],
];
const WRIST = 0;
const MIDDLE_MCP = 9;
export const DEFAULT_MIN_CHANGE = 0.02;

// LandmarkArray JSON -> list of hands, each 21 [x, y, z].
export function handsOf(array) {
  if (!array || !array.values) return [];
  const dims = array.dims || 3;
  const per = 21 * dims;
  const out = [];
  for (let h = 0; h + per <= array.values.length; h += per) {
    const hand = [];
    for (let i = 0; i < 21; i++) {
      const o = h + i * dims;
      hand.push([array.values[o], array.values[o + 1], dims > 2 ? array.values[o + 2] : 0]);
    }
    out.push(hand);
  }
  return out;
}

// Draw one hand; fit = true scales it into the canvas (exemplars), else image coordinates.
export function drawHand(ctx, hand, color = "#2c7", fit = false) {
  const w = ctx.canvas.width;
  const h = ctx.canvas.height;
  let pts = hand.map(([x, y]) => [x * w, y * h]);
  if (fit) {
    const xs = hand.map((p) => p[0]);
    const ys = hand.map((p) => p[1]);
    const [x0, x1, y0, y1] = [Math.min(...xs), Math.max(...xs), Math.min(...ys), Math.max(...ys)];
    const s = 0.8 * Math.min(w / Math.max(x1 - x0, 1e-6), h / Math.max(y1 - y0, 1e-6));
    pts = hand.map(([x, y]) => [w / 2 + (x - (x0 + x1) / 2) * s, h / 2 + (y - (y0 + y1) / 2) * s]);
  }
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = 2;
  ctx.beginPath();
  for (const [a, b] of CONNECTIONS) {
    ctx.moveTo(pts[a][0], pts[a][1]);
    ctx.lineTo(pts[b][0], pts[b][1]);
  }
  ctx.stroke();
  for (const [x, y] of pts) ctx.fillRect(x - 2, y - 2, 4, 4);
}

export function normalisedPose(hand) {
  const [wx, wy] = hand[WRIST];
  const xy = hand.map(([x, y]) => [x - wx, y - wy]);
  const scale = Math.hypot(xy[MIDDLE_MCP][0], xy[MIDDLE_MCP][1]);
  return scale > 1e-9 ? xy.map(([x, y]) => [x / scale, y / scale]) : xy;
}

export function poseDistance(a, b) {
  let sum = 0;
  for (let i = 0; i < a.length; i++) sum += Math.hypot(a[i][0] - b[i][0], a[i][1] - b[i][1]);
  return sum / a.length;
}

// FrameSelector of teaching.py: keeps frames with exactly one hand in a pose new enough.
export class FrameSelector {
  constructor(minChange = DEFAULT_MIN_CHANGE, maxFrames = 40) {
    this.minChange = minChange;
    this.maxFrames = maxFrames;
    this.clear();
  }
  clear() {
    this.kept = [];
    this.poses = [];
    this.stats = { read: 0, kept: 0, noHand: 0, severalHands: 0, tooSimilar: 0 };
  }
  get full() { return this.kept.length >= this.maxFrames; }
  offer(hands) {
    this.stats.read += 1;
    if (hands.length === 0) { this.stats.noHand += 1; return false; }
    if (hands.length > 1) { this.stats.severalHands += 1; return false; }
    const pose = normalisedPose(hands[0]);
    if (this.poses.some((p) => poseDistance(pose, p) < this.minChange)) {
      this.stats.tooSimilar += 1;
      return false;
    }
    this.kept.push(hands[0]);
    this.poses.push(pose);
    this.stats.kept += 1;
    return true;
  }
  landmarks() {
    return { dims: 3, values: this.kept.flat(2) };
  }
  summary() {
    const s = this.stats;
    return `${s.kept} kept of ${s.read} frames (${s.noHand} without a hand, ${s.severalHands} with several, ` +
      `${s.tooSimilar} too like a kept one)`;
  }
}
