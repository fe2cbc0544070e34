// Classes: each class drawn as its stored exemplar hands (skeletons from landmarks, no photos),
// with rename, merge (tick several) and remove.
import * as api from "./api.js";
import { drawHand, handsOf } from "./hands.js";

const COLORS = ["#2c7", "#27c", "#c72", "#a3c", "#c33", "#3aa", "#888", "#7a2"];

async function edit(ctx, method, body, what) {
  try {
    const v = await api.call(method, { modelId: api.model(), note: "console", ...body });
    ctx.report(`${what}: version ${v.version}`, true);
    await classesPage.show(ctx, true);
  } catch (err) { ctx.reportError(err); }
}

function card(ctx, info, exemplars) {
  const div = document.createElement("div");
  div.className = "card";
  div.dataset.class = info.name;
  const h = document.createElement("h3");
  h.textContent = `${info.name}`;
  const meta = document.createElement("p");
  meta.textContent = `task ${info.taskIndex || 0}, ${info.exemplars || 0} exemplars`;
  const canvas = document.createElement("canvas");
  canvas.width = 320;
  canvas.height = 160;
  const hands = exemplars ? handsOf(exemplars.landmarks) : [];
  const ctx2d = canvas.getContext("2d");
  const n = Math.min(hands.length, 8);
  const cellW = 80;
  for (let i = 0; i < n; i++) {  // a 4 x 2 grid of hands
    const sub = document.createElement("canvas");
    sub.width = cellW;
    sub.height = 80;
    drawHand(sub.getContext("2d"), hands[i], COLORS[i % COLORS.length], true);
    ctx2d.drawImage(sub, (i % 4) * cellW, Math.floor(i / 4) * 80);
  }
  canvas.dataset.hands = String(n);
  const row = document.createElement("div");
  row.className = "row";
  const tick = document.createElement("input");
  tick.type = "checkbox";
  tick.className = "merge-pick";
  tick.value = info.name;
  const rename = document.createElement("input");
  rename.size = 8;
  rename.placeholder = "new name";
  rename.className = "rename-to";
  const rb = document.createElement("button");
  rb.textContent = "rename";
  rb.className = "rename";
  rb.addEventListener("click", () =>
    edit(ctx, "RenameClass", { className: info.name, newName: rename.value.trim() }, `renamed ${info.name}`));
  const del = document.createElement("button");
  del.textContent = "remove";
  del.className = "remove";
  del.addEventListener("click", () => {
    if (confirm(`Remove class ${info.name}? (a new version without it; older versions keep it)`)) {
      edit(ctx, "RemoveClass", { className: info.name }, `removed ${info.name}`);
    }
  });
  row.append(tick, rename, rb, del);
  div.append(h, meta, canvas, row);
  return div;
}

export const classesPage = {
  async show(ctx, keepStatus = false) {
    const list = document.getElementById("classes-list");
    list.replaceChildren();
    const classes = await api.call("ListClasses", { modelId: api.model() });
    let exemplars = {};
    try {
      const ex = await api.call("ListExemplars", { modelId: api.model(), limit: 8 });
      for (const c of ex.classes || []) exemplars[c.name] = c;
    } catch (err) {
      exemplars = {};
      if (err.status !== 403) throw err;
      ctx.report("exemplar hands need a token with the teach role");
    }
    for (const info of classes.classes || []) list.append(card(ctx, info, exemplars[info.name]));
    if (!keepStatus && !(classes.classes || []).length) ctx.report("no classes yet");
  },
};

document.getElementById("merge-form").addEventListener("submit", (event) => {
  event.preventDefault();
  const names = [...document.querySelectorAll(".merge-pick:checked")].map((el) => el.value);
  const into = document.getElementById("merge-into").value.trim() || names.join("/");
  const ctx = {
    report: (m, ok) => { const s = document.getElementById("status"); s.textContent = m; s.className = ok ? "ok" : ""; },
    reportError: (e) => { document.getElementById("status").textContent = `${e.status || ""} ${e.message}`; },
  };
  edit(ctx, "MergeClasses", { classNames: names, into }, `merged ${names.join(", ")} into ${into}`);
});
