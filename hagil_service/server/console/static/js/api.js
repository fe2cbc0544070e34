// The console's HTTP/JSON API client: POST /v1/<Method>, bodies in protobuf's JSON mapping.
// The token lives in sessionStorage (this tab only) and travels in the Authorization header, never
// in a URL; every call carries the X-Hagil-CSRF header the server requires.

const TOKEN_KEY = "hagil.token";
const MODEL_KEY = "hagil.model";

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

export function token() { return sessionStorage.getItem(TOKEN_KEY) || ""; }
export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value); else sessionStorage.removeItem(TOKEN_KEY);
}
export function model() { return sessionStorage.getItem(MODEL_KEY) || "default"; }
export function setModel(value) { sessionStorage.setItem(MODEL_KEY, value || "default"); }

function headers() {
  const h = { "Content-Type": "application/json", "X-Hagil-CSRF": "1" };
  const t = token();
  if (t) h.Authorization = "Bearer " + t;
  return h;
}

async function failure(response) {
  let body = {};
  try { body = await response.json(); } catch (e) { /* not JSON */ }
  return new ApiError(response.status, body.code || 0, body.message || response.statusText);
}

export async function call(method, body = {}) {
  const response = await fetch("/v1/" + method, {
    method: "POST", headers: headers(), body: JSON.stringify(body), credentials: "omit",
  });
  if (!response.ok) throw await failure(response);
  return response.json();
}

// A server-streaming method (AddClass, UpdateClass): onMessage(result) per NDJSON line.
export async function stream(method, body, onMessage) {
  const response = await fetch("/v1/" + method, {
    method: "POST", headers: headers(), body: JSON.stringify(body), credentials: "omit",
  });
  if (!response.ok) throw await failure(response);
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  let last = null;
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffer += decoder.decode(value, { stream: true });
    let nl;
    while ((nl = buffer.indexOf("\n")) >= 0) {
      const line = buffer.slice(0, nl).trim();
      buffer = buffer.slice(nl + 1);
      if (!line) continue;
      const item = JSON.parse(line);
      if (item.error) throw new ApiError(200, item.error.code, item.error.message);
      last = item.result;
      onMessage(last);
    }
  }
  return last;
}

// StreamPredict as a session: open with a StreamConfig, then one frame per call.
export class PredictStream {
  async open(config) {
    const out = await call("StreamPredict", config);
    this.id = out.streamId;
    return this;
  }
  async frame(frame) {
    const response = await fetch("/v1/StreamPredict/" + this.id, {
      method: "POST", headers: headers(), body: JSON.stringify(frame), credentials: "omit",
    });
    if (!response.ok) throw await failure(response);
    return response.json();
  }
  async close() {
    if (!this.id) return;
    const id = this.id;
    this.id = null;
    try {
      await fetch("/v1/StreamPredict/" + id, { method: "DELETE", headers: headers(), credentials: "omit" });
    } catch (e) { /* gone already */ }
  }
}

export function bytesToBase64(buffer) {
  const bytes = new Uint8Array(buffer);
  let text = "";
  for (let i = 0; i < bytes.length; i += 0x8000) {
    text += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  }
  return btoa(text);
}
