// The webcam: a stream into a <video>, and JPEG frames of it (canvas.toBlob) for the API.
import { bytesToBase64 } from "./api.js";

export const WIDTH = 320;
export const HEIGHT = 240;
const grab = document.createElement("canvas");
grab.width = WIDTH;
grab.height = HEIGHT;

let shared = null;

export async function startCamera(video) {
  if (!shared) {
    if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
      throw new Error("no webcam access here (the page needs https or localhost)");
    }
    shared = await navigator.mediaDevices.getUserMedia({
      video: { width: WIDTH, height: HEIGHT }, audio: false,
    });
  }
  if (video.srcObject !== shared) {
    video.srcObject = shared;
    await video.play().catch(() => {});
  }
  if (video.readyState < 2) {
    await new Promise((resolve) => video.addEventListener("loadeddata", resolve, { once: true }));
  }
  return shared;
}

// One frame as base64 JPEG (the proto's bytes field in JSON), with its capture time.
export async function jpegFrame(video, quality = 0.8) {
  const t = performance.now();
  grab.getContext("2d").drawImage(video, 0, 0, WIDTH, HEIGHT);
  const blob = await new Promise((resolve) => grab.toBlob(resolve, "image/jpeg", quality));
  return { data: bytesToBase64(await blob.arrayBuffer()), capturedAt: t };
}

export function sizeOverlay(canvas) {
  canvas.width = WIDTH;
  canvas.height = HEIGHT;
  return canvas.getContext("2d");
}
