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
    let offset = 12 * (m.vertices + m.faces);
    const values = (present) => {
      if (!present) return null;
      const v = new Float32Array(buffer, offset, m.vertices);
      offset += 4 * m.vertices;
      return v;
    };
    const distance = values(m.has_distance), sigma = values(m.has_sigma);
    const mesh = new Mesh(state.gl, faces, m.vertices);
    mesh.update(positions);
    recon.meshes.push(Object.assign({ index, mesh, positions, distance, sigma }, m));
  }
  setupColorModes(info);
  control("weight-label").hidden = !info.weight_change;
  control("weight-change").value = "0";
  control("weight-value").textContent = "0";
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

// ---- colours: distance to the scan, or the posterior σ ----
const COLOR_MODES = {
  distance: { label: "distance to the input scan", key: "distance", max: "distance_color_max_mm" },
  sigma: { label: "posterior σ (not calibrated)", key: "sigma", max: "sigma_color_max_mm" },
};

// The options the reconstruction's meshes allow; the first available one is chosen.
function setupColorModes(info) {
  const select = control("color-mode");
  const available = Object.keys(COLOR_MODES).filter((mode) =>
    recon.meshes.some((m) => m[COLOR_MODES[mode].key]));
  select.replaceChildren(new Option("none", "none"),
    ...available.map((mode) => new Option(COLOR_MODES[mode].label, mode)));
  select.value = available.length > 0 ? available[0] : "none";
  control("color-mode-label").hidden = available.length === 0;
  updateColorBar(info);
}

function updateColorBar(info = recon.info) {
  const mode = COLOR_MODES[control("color-mode").value];
  control("colorbar").hidden = !mode;
  recon.colorRange = null;
  if (!mode) return;
  const max = info[mode.max];
  const ticks = [0, 0.25, 0.5, 0.75, 1].map((f, k) =>
    (k === 4 ? "≥ " : "") + Number((f * max).toFixed(2)) + (k === 4 ? " mm" : ""));
  control("colorbar-ticks").replaceChildren(...ticks.map((t) => {
    const span = document.createElement("span");
    span.textContent = t;
    return span;
  }));
  const shown = recon.meshes.map((m) => m[mode.key]).filter((v) => v);
  let low = Infinity, high = -Infinity;
  for (const values of shown) {
    for (const v of values) { if (v < low) low = v; if (v > high) high = v; }
  }
  control("colorbar-label").textContent = `${mode.label}: ${low.toFixed(3)} – ` +
    `${high.toFixed(3)} mm`;
  recon.colorRange = [low, high];
}

// Puts the current mode's values on `m`'s mesh; the value shown red, or 0 (no colours).
function colorValues(m) {
  const mode = COLOR_MODES[control("color-mode").value];
  const values = mode ? m[mode.key] : null;
  m.mesh.setValues(values, values ? mode.key : null);
  return values ? recon.info[mode.max] : 0;
}

// ---- weight change (§6.3) of a face scan: the scan and the fitted skin move, the skull stays ----
const weight = { inFlight: false, pending: false };

function changeWeight() {
  if (weight.inFlight) { weight.pending = true; return; }
  weight.inFlight = true;
  weight.pending = false;
  state.extraInFlight = true;
  const sigma = Number(control("weight-change").value);
  control("weight-value").textContent = sigma.toFixed(2);
  if (control("color-mode").value === "distance") {
    // The distances are the fit's; the moved skin is not compared with the moved scan.
    control("color-mode").value = "none";
    updateColorBar();
  }
  const body = JSON.stringify({ sigma });
  api("/api/reconstruction/weight", { method: "POST", body,
    headers: { "content-type": "application/json" } })
    .then((response) => response.arrayBuffer())
    .then((buffer) => {
      const values = new Float32Array(buffer);
      const scan = recon.meshes.find((m) => m.role === "scan");
      const skin = recon.meshes.find((m) => m.role === "skin");
      const split = 3 * scan.vertices;
      scan.positions = values.slice(0, split);
      skin.positions = values.slice(split);
      scan.mesh.update(scan.positions);
      skin.mesh.update(skin.positions);
      if (recon.selected !== skin.index) selectSkin(skin.index);
    })
    .catch((e) => report(e.message))
    .finally(() => {
      weight.inFlight = false;
      state.extraInFlight = false;
      if (weight.pending) changeWeight();
      else requestDraw();
    });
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
  control("weight-change").addEventListener("input", changeWeight);
  control("color-mode").addEventListener("change", () => { updateColorBar(); requestDraw(); });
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

