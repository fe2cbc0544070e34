// The console's shell: the session form (model, token), the page router (#models, #classes,
// #evaluate, #teach, #live) and the status line every page reports to.
import * as api from "./api.js";
import { classesPage } from "./classes.js";
import { evaluatePage } from "./evaluate.js";
import { livePage } from "./live.js";
import { modelsPage } from "./models.js";
import { teachPage } from "./teach.js";

const pages = { models: modelsPage, classes: classesPage, evaluate: evaluatePage, teach: teachPage, live: livePage };
let current = null;

export function report(message, ok = false) {
  const el = document.getElementById("status");
  el.textContent = message;
  el.className = ok ? "ok" : "";
}

export function reportError(err) {
  const who = err.status === 401 ? " (check the token)" : "";
  report(`${err.status ? err.status + " " : ""}${err.message}${who}`);
}

function markModel() {
  for (const el of document.querySelectorAll(".model-name")) el.textContent = api.model();
}

async function show() {
  const name = (location.hash || "#models").slice(1);
  const page = pages[name] || modelsPage;
  if (current && current !== page && current.hide) current.hide();
  current = page;
  for (const el of document.querySelectorAll(".page")) el.classList.toggle("active", el.id === "page-" + name);
  for (const a of document.querySelectorAll("nav a")) a.classList.toggle("active", a.dataset.page === name);
  markModel();
  report("");
  try {
    await page.show({ report, reportError });
  } catch (err) {
    reportError(err);
  }
}

function start() {
  const form = document.getElementById("session");
  document.getElementById("model").value = api.model();
  form.addEventListener("submit", (event) => {
    event.preventDefault();
    const tokenInput = document.getElementById("token");
    if (tokenInput.value) api.setToken(tokenInput.value.trim());
    tokenInput.value = "";
    tokenInput.placeholder = api.token() ? "(set for this tab)" : "(none)";
    api.setModel(document.getElementById("model").value.trim());
    show();
  });
  document.getElementById("token").placeholder = api.token() ? "(set for this tab)" : "(none)";
  window.addEventListener("hashchange", show);
  show();
}

start();
