// Models: the list, each model's versions with their lineage, open-set thresholds, and rollback.
import * as api from "./api.js";

function cell(row, text) {
  const td = row.insertCell();
  td.textContent = text;
  return td;
}

function when(ts) { return ts ? new Date(ts).toISOString().replace("T", " ").slice(0, 19) : ""; }
function pct(x) { return x === undefined ? "" : (100 * x).toFixed(1) + "%"; }

async function showVersions(ctx) {
  const body = document.querySelector("#versions-list tbody");
  body.replaceChildren();
  for (const el of document.querySelectorAll(".model-name")) el.textContent = api.model();
  let out;
  try {
    out = await api.call("ListVersions", { modelId: api.model() });
  } catch (err) {
    if (err.status !== 404) throw err;
    ctx.report(`model ${api.model()} has no version yet`);
    return;
  }
  for (const v of (out.versions || []).slice().reverse()) {
    const row = body.insertRow();
    if (v.current) row.className = "current";
    cell(row, v.version + (v.current ? " (current)" : ""));
    cell(row, v.operation || v.kind || "");
    const added = (v.newClasses || []).length ? ` (+${v.newClasses.join(", ")})` : "";
    cell(row, (v.classNames || []).join(", ") + added);
    cell(row, v.parentVersion ? (v.parentModelId ? v.parentModelId + " " : "") + v.parentVersion : "");
    cell(row, v.note || "");
    const acc = v.accuracy || {};
    cell(row, acc.hasOverall ? `${pct(acc.overall)} on ${acc.samples}` : "");
    const os = v.openSet || {};
    cell(row, os.enabled ? `${(os.threshold || 0).toFixed(2)} ${os.score} (${pct(os.accepted || 0)} of ${os.samples || 0})` : "off");
    cell(row, when(v.createdAt));
    const action = row.insertCell();
    if (!v.current) {
      const b = document.createElement("button");
      b.textContent = "roll back to " + v.version;
      b.className = "rollback";
      b.dataset.version = v.version;
      b.addEventListener("click", async () => {
        try {
          const nv = await api.call("Rollback", { modelId: api.model(), version: v.version, note: "console" });
          ctx.report(`version ${nv.version} is current (rolled back to ${v.version})`, true);
          await modelsPage.show(ctx);
        } catch (err) { ctx.reportError(err); }
      });
      action.append(b);
    }
  }
}

export const modelsPage = {
  async show(ctx) {
    const out = await api.call("ListModels", {});
    const body = document.querySelector("#models-list tbody");
    body.replaceChildren();
    const ids = document.getElementById("model-ids");
    ids.replaceChildren();
    for (const m of out.models || []) {
      const row = body.insertRow();
      if (m.modelId === api.model()) row.className = "selected";
      const link = document.createElement("a");
      link.href = "#models";
      link.textContent = m.modelId;
      link.addEventListener("click", (e) => {
        e.preventDefault();
        api.setModel(m.modelId);
        document.getElementById("model").value = m.modelId;
        modelsPage.show(ctx);
      });
      row.insertCell().append(link);
      cell(row, m.currentVersion || "0");
      cell(row, m.numVersions || 0);
      cell(row, (m.classNames || []).join(", "));
      cell(row, m.strategy || "");
      cell(row, m.pendingJobs || 0);
      const opt = document.createElement("option");
      opt.value = m.modelId;
      ids.append(opt);
    }
    await showVersions(ctx);
  },
};
