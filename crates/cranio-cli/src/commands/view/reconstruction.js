// cranio view: the reconstruction mode (a reconstruction folder, or the fit of an uploaded scan:
// input scan, estimate, FSTT variants, figures) and the upload. Loaded after viewer.js, whose
// helpers (api, Mesh, frameModel, download, …) it uses.
"use strict";

// ---- reconstruction mode ----
const recon = { info: null, meshes: [], selected: -1, active: false };

function formatMm(value) {
  return typeof value === "number" ? value.toFixed(3) + " mm" : "–";
}

async function loadReconstruction() {
  const info = await (await api("/api/reconstruction")).json();
  recon.info = info;
  recon.meshes = [];
  for (const [index, m] of info.meshes.entries()) {
    const buffer = await (await api(`/api/reconstruction/mesh?index=${index}`)).arrayBuffer();
    const positions = new Float32Array(buffer, 0, 3 * m.vertices);
    const faces = new Uint32Array(buffer, 12 * m.vertices, 3 * m.faces);
    const mesh = new Mesh(state.gl, faces, m.vertices);
    mesh.update(positions);
    recon.meshes.push(Object.assign({ index, mesh, positions }, m));
  }
  control("reconstruction").hidden = false;
  control("variants").replaceChildren();
  control("reconstruction-downloads").replaceChildren();
  let figures = `fit RMS ${formatMm(info.rms_mm)}` +
    (info.iterations ? `, ${info.iterations} iterations` : "") +
    (info.model ? ` (${info.model})` : "");
  if (info.report) {
    figures += ` · vs reference: RMS ${formatMm(info.report.rms_mm)}, mean ` +
      `${formatMm(info.report.mean_mm)}, p95 ${formatMm(info.report.p95_mm)}, max ` +
      `${formatMm(info.report.max_mm)}`;
  }
  control("reconstruction-figures").textContent = figures;
  control("show-scan-label").hidden = !recon.meshes.some((m) => m.role === "scan");
  const skins = recon.meshes.filter((m) => m.role === "skin" || m.role === "variant")
    .sort((a, b) => (a.role === "skin" ? -1 : b.role === "skin" ? 1 : a.value - b.value));
  for (const m of skins) {
    const button = document.createElement("button");
    button.type = "button";
    button.dataset.index = String(m.index);
    button.textContent = m.role === "skin" ? "fitted" : (m.value > 0 ? "+" : "") + m.value.toFixed(2) + " σ";
    button.addEventListener("click", () => selectSkin(m.index));
    control("variants").appendChild(button);
  }
  for (const m of recon.meshes) {
    const button = document.createElement("button");
    button.type = "button";
    button.textContent = m.name;
    const url = `/api/reconstruction/mesh.ply?index=${m.index}&token=${encodeURIComponent(TOKEN)}`;
    button.addEventListener("click", () => download(url, m.name));
    control("reconstruction-downloads").appendChild(button);
  }
  if (skins.length > 0) selectSkin(skins[0].index);
}

// ---- upload and fit ----
let lastFit = Promise.resolve(null);

// Posts `file` to the server's fit, shows its states as they stream in, then shows the result
// as the reconstruction. Resolves to the fit's params (rms_mm, c, w, …).
async function uploadAndFit(file, kind) {
  const status = control("fit-status");
  if (file.size > state.info.max_upload) {
    throw new Error(`${file.name}: larger than the server accepts (--max-upload)`);
  }
  status.textContent = `uploading ${file.name} …`;
  const query = new URLSearchParams({ kind, name: file.name });
  const response = await api("/api/fit?" + query.toString(), { method: "POST", body: file });
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffered = "", result = null;
  for (;;) {
    const { value, done } = await reader.read();
    if (done) break;
    buffered += decoder.decode(value, { stream: true });
    let end;
    while ((end = buffered.indexOf("\n")) >= 0) {
      const line = buffered.slice(0, end).trim();
      buffered = buffered.slice(end + 1);
      if (!line) continue;
      const message = JSON.parse(line);
      if (message.state) {
        status.textContent = `fit iteration ${message.state.iteration}: ` +
          `RMS ${message.state.rms_mm.toFixed(3)} mm`;
      } else if (message.done) {
        result = message.done;
      } else if (message.error) {
        throw new Error(message.error);
      }
    }
  }
  if (!result) throw new Error(`${file.name}: the fit ended without a result`);
  status.textContent = `${file.name}: fit RMS ${result.rms_mm.toFixed(3)} mm`;
  await loadReconstruction();
  setMode("reconstruction");
  return result;
}

function startFit(file) {
  lastFit = uploadAndFit(file, control("fit-kind").value).catch((e) => {
    report(e.message);
    return null;
  });
}

function setupUpload() {
  control("fit-file").addEventListener("change", () => {
    const file = control("fit-file").files[0];
    if (file) startFit(file);
  });
  canvas.addEventListener("dragover", (e) => e.preventDefault());
  canvas.addEventListener("drop", (e) => {
    e.preventDefault();
    const file = e.dataTransfer.files[0];
    if (file) startFit(file);
  });
}

function selectSkin(index) {
  recon.selected = index;
  document.querySelectorAll("#variants button").forEach((b) =>
    b.setAttribute("aria-pressed", String(Number(b.dataset.index) === index)));
  requestDraw();
}

// Shows the reconstruction (`"reconstruction"`) or the model with its sliders (`"model"`).
function setMode(mode) {
  recon.active = mode === "reconstruction" && recon.info !== null;
  control("model-controls").hidden = recon.active;
  document.querySelectorAll("input[name=mode]").forEach((r) => { r.checked = r.value === mode; });
  if (recon.active) {
    const shown = recon.meshes.filter((m) => m.role !== "scan").map((m) => m.positions);
    frameModel(shown.length > 0 ? concatenate(shown) : recon.meshes[0].positions);
  } else {
    frameModel(state.positions);
  }
}

function concatenate(arrays) {
  const out = new Float32Array(arrays.reduce((n, a) => n + a.length, 0));
  let offset = 0;
  for (const a of arrays) { out.set(a, offset); offset += a.length; }
  return out;
}

