// cranio view: the page's logic. Plain JavaScript and WebGL2, no library.
//
// The server evaluates Eq. 5 (POST /api/evaluate → f32 positions, skin first); this script
// draws the skull (opaque, bone colour) and the skin (semi-transparent), turns them with the
// mouse or touch, and shows a slider's moves from the derivative along it (see "evaluation").
// `window.cranioViewer` lets tests and scripts read the state and the timings.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const BONE = [0.89, 0.85, 0.74];
const SKIN = [0.93, 0.72, 0.62];
const BACKGROUND = [0.15, 0.16, 0.18];
const SCAN = [0.55, 0.7, 0.9];
const SLIDER_RANGE = 3;

const errors = [];
function report(message) {
  errors.push(String(message));
  document.getElementById("status").textContent = String(message);
}
window.addEventListener("error", (e) => report(e.message));
window.addEventListener("unhandledrejection", (e) => report(e.reason));

async function api(path, options = {}) {
  const headers = Object.assign({ "x-cranio-token": TOKEN }, options.headers || {});
  const response = await fetch(path, Object.assign({}, options, { headers }));
  if (!response.ok) {
    throw new Error(`${path}: ${response.status} ${(await response.text()).trim()}`);
  }
  return response;
}

// ---- small matrix helpers (column-major 4 × 4) ----
function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2);
  const m = new Float32Array(16);
  m[0] = f / aspect; m[5] = f; m[10] = (far + near) / (near - far); m[11] = -1;
  m[14] = (2 * far * near) / (near - far);
  return m;
}
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const dot3 = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
function normalize(a) {
  const l = Math.hypot(a[0], a[1], a[2]) || 1;
  return [a[0] / l, a[1] / l, a[2] / l];
}
function lookAt(eye, target, up) {
  const z = normalize(sub(eye, target));
  const x = normalize(cross(up, z));
  const y = cross(z, x);
  return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0,
    -dot3(x, eye), -dot3(y, eye), -dot3(z, eye), 1]);
}
function multiply(a, b) {
  const m = new Float32Array(16);
  for (let c = 0; c < 4; c++) {
    for (let r = 0; r < 4; r++) {
      let s = 0;
      for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
      m[c * 4 + r] = s;
    }
  }
  return m;
}

// ---- WebGL ----
const VERTEX_SHADER = `#version 300 es
in vec3 position;
in vec3 normal;
in float value;
uniform mat4 projection;
uniform mat4 view;
out vec3 viewNormal;
out vec3 viewPosition;
out float vertexValue;
void main() {
  vertexValue = value;
  vec4 p = view * vec4(position, 1.0);
  viewPosition = p.xyz;
  viewNormal = mat3(view) * normal;
  gl_Position = projection * p;
  gl_PointSize = 2.0;
}`;
const FRAGMENT_SHADER = `#version 300 es
precision highp float;
in vec3 viewNormal;
in vec3 viewPosition;
in float vertexValue;
uniform vec4 color;
// > 0: colour by the per-vertex value, blue (0) → cyan → green → yellow → red (≥ valueMax).
uniform float valueMax;
uniform bool lit;
uniform bool screenNormals;
out vec4 fragment;
void main() {
  if (!lit) { fragment = color; return; }
  vec3 n;
  if (screenNormals) {
    // The facet's normal, towards the eye.
    n = normalize(cross(dFdx(viewPosition), dFdy(viewPosition)));
  } else {
    n = normalize(viewNormal);
    if (!gl_FrontFacing) n = -n;
  }
  vec3 toEye = normalize(-viewPosition);
  float diffuse = max(dot(n, toEye), 0.0);
  float specular = pow(max(dot(reflect(-toEye, n), toEye), 0.0), 24.0);
  vec3 base = color.rgb;
  if (valueMax > 0.0) {
    float t = 4.0 * clamp(vertexValue / valueMax, 0.0, 1.0);
    base = t < 1.0 ? mix(vec3(0, 0, 1), vec3(0, 1, 1), t)
      : t < 2.0 ? mix(vec3(0, 1, 1), vec3(0, 1, 0), t - 1.0)
      : t < 3.0 ? mix(vec3(0, 1, 0), vec3(1, 1, 0), t - 2.0)
      : mix(vec3(1, 1, 0), vec3(1, 0, 0), t - 3.0);
    if (isnan(vertexValue)) base = vec3(0.5);
  }
  vec3 rgb = base * (0.28 + 0.72 * diffuse) + vec3(0.12 * specular);
  fragment = vec4(rgb, color.a);
}`;

function compile(gl, type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) {
    throw new Error("shader: " + gl.getShaderInfoLog(shader));
  }
  return shader;
}

function program(gl) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, VERTEX_SHADER));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT_SHADER));
  gl.bindAttribLocation(p, 0, "position");
  gl.bindAttribLocation(p, 1, "normal");
  gl.bindAttribLocation(p, 2, "value");
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) {
    throw new Error("program: " + gl.getProgramInfoLog(p));
  }
  const uniform = (name) => gl.getUniformLocation(p, name);
  return { p, projection: uniform("projection"), view: uniform("view"), color: uniform("color"),
    lit: uniform("lit"), screenNormals: uniform("screenNormals"), valueMax: uniform("valueMax") };
}

// Unique edges of `faces` (u32 triples) as line indices.
function edges(faces) {
  const seen = new Set();
  const lines = [];
  for (let f = 0; f < faces.length; f += 3) {
    for (let e = 0; e < 3; e++) {
      const a = faces[f + e], b = faces[f + (e + 1) % 3];
      const key = a < b ? a * 4294967296 + b : b * 4294967296 + a;
      if (!seen.has(key)) { seen.add(key); lines.push(a, b); }
    }
  }
  return new Uint32Array(lines);
}

// Area-weighted vertex normals of `positions` (xyz) with `faces`.
function vertexNormals(positions, faces) {
  const n = new Float32Array(positions.length);
  for (let f = 0; f < faces.length; f += 3) {
    const a = 3 * faces[f], b = 3 * faces[f + 1], c = 3 * faces[f + 2];
    const ux = positions[b] - positions[a], uy = positions[b + 1] - positions[a + 1],
      uz = positions[b + 2] - positions[a + 2];
    const vx = positions[c] - positions[a], vy = positions[c + 1] - positions[a + 1],
      vz = positions[c + 2] - positions[a + 2];
    const nx = uy * vz - uz * vy, ny = uz * vx - ux * vz, nz = ux * vy - uy * vx;
    n[a] += nx; n[a + 1] += ny; n[a + 2] += nz;
    n[b] += nx; n[b + 1] += ny; n[b + 2] += nz;
    n[c] += nx; n[c + 1] += ny; n[c + 2] += nz;
  }
  for (let i = 0; i < n.length; i += 3) {
    const l = Math.hypot(n[i], n[i + 1], n[i + 2]) || 1;
    n[i] /= l; n[i + 1] /= l; n[i + 2] /= l;
  }
  return n;
}

class Mesh {
  constructor(gl, faces, vertexCount) {
    this.gl = gl;
    this.faces = faces;
    this.vertexCount = vertexCount;
    this.vao = gl.createVertexArray();
    gl.bindVertexArray(this.vao);
    this.positionBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.positionBuffer);
    gl.bufferData(gl.ARRAY_BUFFER, vertexCount * 12, gl.DYNAMIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
    this.normalBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, this.normalBuffer);
    gl.bufferData(gl.ARRAY_BUFFER, vertexCount * 12, gl.DYNAMIC_DRAW);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 3, gl.FLOAT, false, 0, 0);
    this.indexBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.indexBuffer);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, faces, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    this.lineVao = gl.createVertexArray();
    gl.bindVertexArray(this.lineVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, this.positionBuffer);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
    const lines = edges(faces);
    this.lineCount = lines.length;
    this.lineBuffer = gl.createBuffer();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, this.lineBuffer);
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, lines, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
  }

  // New positions (xyz, f32) into the existing buffer; with `withNormals` false the normals
  // are left stale and the mesh is shaded by screen-space derivatives (`hasNormals`).
  update(positions, withNormals = true) {
    const gl = this.gl;
    gl.bindBuffer(gl.ARRAY_BUFFER, this.positionBuffer);
    gl.bufferSubData(gl.ARRAY_BUFFER, 0, positions);
    this.hasNormals = withNormals;
    if (withNormals) {
      gl.bindBuffer(gl.ARRAY_BUFFER, this.normalBuffer);
      gl.bufferSubData(gl.ARRAY_BUFFER, 0, vertexNormals(positions, this.faces));
    }
  }

  // Per-vertex values for the colour map (`#V` floats), or none; `kind` names them so that the
  // same values are not uploaded again.
  setValues(values, kind) {
    if (this.valuesKind === kind) return;
    const gl = this.gl;
    this.valuesKind = kind;
    gl.bindVertexArray(this.vao);
    if (values) {
      if (!this.valueBuffer) this.valueBuffer = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, this.valueBuffer);
      gl.bufferData(gl.ARRAY_BUFFER, values, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(2);
      gl.vertexAttribPointer(2, 1, gl.FLOAT, false, 0, 0);
    } else {
      gl.disableVertexAttribArray(2);
    }
    gl.bindVertexArray(null);
  }

  // Triangles, or points for a mesh without faces (a point cloud).
  draw() {
    this.gl.bindVertexArray(this.vao);
    if (this.faces.length === 0) {
      this.gl.drawArrays(this.gl.POINTS, 0, this.vertexCount);
    } else {
      this.gl.drawElements(this.gl.TRIANGLES, this.faces.length, this.gl.UNSIGNED_INT, 0);
    }
  }

  drawLines() {
    this.gl.bindVertexArray(this.lineVao);
    this.gl.drawElements(this.gl.LINES, this.lineCount, this.gl.UNSIGNED_INT, 0);
  }
}

// ---- camera ----
const VIEWS = { front: [0, 0], side: [Math.PI / 2, 0], top: [Math.PI, 1.55] };
const camera = { yaw: 0, pitch: 0, distance: 500, target: [0, 0, 0], home: [0, 0, 0], radius: 200 };

function eyeBasis() {
  const cp = Math.cos(camera.pitch);
  const forward = [cp * Math.sin(camera.yaw), Math.sin(camera.pitch), cp * Math.cos(camera.yaw)];
  const right = normalize(cross([0, 1, 0], forward));
  const up = cross(forward, right);
  return { forward, right, up };
}

function viewMatrix() {
  const { forward } = eyeBasis();
  const eye = camera.target.map((t, i) => t + camera.distance * forward[i]);
  return lookAt(eye, camera.target, [0, 1, 0]);
}

function setView(name) {
  [camera.yaw, camera.pitch] = VIEWS[name];
  camera.target = camera.home.slice();
  camera.distance = 2.6 * camera.radius;
  requestDraw();
}

// ---- state ----
const state = {
  info: null, gl: null, program: null, skin: null, skull: null,
  positions: null, frames: 0, c_skull: [], c_fstt: [],
  // Milliseconds of the last shown change: from the input event to its handler (`input`), its
  // request (0 when the page computed it), the positions from the kept line, the buffer
  // uploads, the draw up to gl.finish(), and `total` from the input event to the end of that
  // frame; `end` is that frame's performance.now().
  timings: { input: null, fetch: null, positions: null, update: null, draw: null, total: null,
    end: null, path: null },
  inFlight: false, pending: false, waiters: [], drawQueued: false, lastEvalSeconds: null,
  lastEvalPath: null, lastMoved: null, unshownSince: null, moves: 0, normalsTimer: null,
  // Set while the reconstruction's weight change is being fetched (reconstruction.js).
  extraInFlight: false,
};
const canvas = document.getElementById("view");
const control = (id) => document.getElementById(id);

// The canvas's CSS size, kept by a ResizeObserver.
const canvasSize = { width: canvas.clientWidth, height: canvas.clientHeight };
new ResizeObserver((entries) => {
  const box = entries[entries.length - 1].contentRect;
  canvasSize.width = box.width;
  canvasSize.height = box.height;
  requestDraw();
}).observe(canvas);

function requestDraw() {
  // Nothing to draw before the model's meshes are made (a resize may come first).
  if (state.drawQueued || !state.skull) return;
  state.drawQueued = true;
  requestAnimationFrame(draw);
}

function draw() {
  const start = performance.now();
  state.drawQueued = false;
  const gl = state.gl, prog = state.program;
  // The size from the last layout (reading clientWidth here would force one per slider move).
  const width = Math.max(1, Math.round(canvasSize.width * devicePixelRatio));
  const height = Math.max(1, Math.round(canvasSize.height * devicePixelRatio));
  if (canvas.width !== width || canvas.height !== height) {
    canvas.width = width; canvas.height = height;
  }
  gl.viewport(0, 0, width, height);
  gl.clearColor(BACKGROUND[0], BACKGROUND[1], BACKGROUND[2], 1);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  gl.useProgram(prog.p);
  const near = Math.max(0.1, camera.distance - 4 * camera.radius);
  gl.uniformMatrix4fv(prog.projection, false,
    perspective(0.6, width / height, near, camera.distance + 4 * camera.radius));
  gl.uniformMatrix4fv(prog.view, false, viewMatrix());
  gl.enable(gl.DEPTH_TEST);
  const wireframe = control("wireframe").checked;
  const items = sceneItems();
  // Opaque surfaces first, then the transparent ones without writing depth.
  for (const item of items.filter((i) => i.opacity >= 1).concat(items.filter((i) => i.opacity < 1))) {
    drawItem(item, wireframe);
  }
  gl.depthMask(true);
  gl.finish();
  state.timings.draw = performance.now() - start;
  state.frames += 1;
  if (!state.inFlight && !state.pending && !state.extraInFlight) resolveWaiters();
}

// What to draw: `{mesh, color, opacity, edgeColor}` for the model or the reconstruction.
function sceneItems() {
  const items = [];
  const showSkull = control("show-skull").checked, showSkin = control("show-skin").checked;
  const opacity = Number(control("skin-opacity").value);
  const skinEdges = [0.55, 0.35, 0.3];
  if (recon.active) {
    const skull = recon.meshes.find((m) => m.role === "skull");
    if (showSkull && skull) {
      items.push({ mesh: skull.mesh, color: BONE, opacity: 1, valueMax: colorValues(skull) });
    }
    const skin = recon.meshes[recon.selected];
    if (showSkin && skin) {
      items.push({ mesh: skin.mesh, color: SKIN, opacity, edgeColor: skinEdges,
        valueMax: colorValues(skin) });
    }
    const scan = recon.meshes.find((m) => m.role === "scan");
    if (control("show-scan").checked && scan) {
      items.push({ mesh: scan.mesh, color: SCAN, opacity: 0.35, lit: scan.faces > 0 });
    }
  } else {
    if (showSkull) items.push({ mesh: state.skull, color: BONE, opacity: 1 });
    if (showSkin) items.push({ mesh: state.skin, color: SKIN, opacity, edgeColor: skinEdges });
  }
  return items;
}

function drawItem(item, wireframe) {
  const gl = state.gl, prog = state.program;
  const transparent = item.opacity < 1;
  if (transparent) {
    gl.enable(gl.BLEND);
    gl.blendFunc(gl.SRC_ALPHA, gl.ONE_MINUS_SRC_ALPHA);
  } else {
    gl.disable(gl.BLEND);
  }
  gl.depthMask(!transparent);
  gl.uniform1i(prog.lit, item.lit === false ? 0 : 1);
  gl.uniform1i(prog.screenNormals, item.mesh.hasNormals ? 0 : 1);
  gl.uniform1f(prog.valueMax, item.valueMax || 0);
  gl.uniform4f(prog.color, item.color[0], item.color[1], item.color[2], item.opacity);
  gl.enable(gl.POLYGON_OFFSET_FILL);
  gl.polygonOffset(1, 1);
  item.mesh.draw();
  gl.disable(gl.POLYGON_OFFSET_FILL);
  if (wireframe && item.mesh.faces.length > 0) {
    const edge = item.edgeColor || item.color.map((c) => 0.4 * c);
    gl.uniform1i(prog.lit, 0);
    gl.uniform1f(prog.valueMax, 0);
    gl.uniform4f(prog.color, edge[0], edge[1], edge[2], Math.min(1, item.opacity + 0.2));
    item.mesh.drawLines();
  }
}

// ---- evaluation ----
// A slider changes one coordinate c_k while the others stay, and Eq. 5 is affine in it: the
// page asks the server once for the positions X at the others' values and the derivative D
// along c_k (`POST /api/direction`), then shows each move as X + (c_k − c_k⁰)·D itself (one
// f32 rounding off Eq. 5). Other changes (reset, random face) ask for Eq. 5
// (`POST /api/evaluate`). One request is in flight at a time; moves made meanwhile are
// coalesced and the latest one is shown when it returns.
const line = { key: null, mode: null, index: -1, c0: 0, base: null, derivative: null };

// Identifies a line: the slider and every other coordinate's value.
function lineKey(mode, index) {
  const c_skull = state.c_skull.slice(), c_fstt = state.c_fstt.slice();
  (mode === "skull" ? c_skull : c_fstt)[index] = null;
  return JSON.stringify([mode, index, c_skull, c_fstt]);
}

// Shows the current coordinates: from the kept line when the last move was along it, else
// after a request. `inputTime` (performance.now() clock) is when the change was asked for;
// `path` names how the frame was produced ("page", or "request" when it waited for one).
function update(inputTime, path = "page") {
  if (state.unshownSince === null) state.unshownSince = inputTime;
  const moved = state.lastMoved;
  if (moved && !state.inFlight && line.key === lineKey(moved.mode, moved.index)) {
    showLine(path);
  } else {
    request();
  }
}

function showLine(path) {
  const start = performance.now();
  const c = (line.mode === "skull" ? state.c_skull : state.c_fstt)[line.index];
  const t = c - line.c0, base = line.base, derivative = line.derivative;
  if (!state.positions || state.positions.length !== base.length || state.positions === base) {
    state.positions = new Float32Array(base.length);
  }
  const positions = state.positions;
  for (let i = 0; i < positions.length; i++) positions[i] = base[i] + t * derivative[i];
  state.timings.positions = performance.now() - start;
  if (path === "page") state.timings.fetch = 0;
  showPositions(positions, path);
}

// Uploads `positions` (skin then skull) without normals (the shader shades by screen-space
// derivatives until `refreshNormals` has run), draws the frame and records its timings.
function showPositions(positions, path) {
  const start = performance.now();
  const split = 3 * state.info.n_skin;
  state.positions = positions;
  state.skin.update(positions.subarray(0, split), false);
  state.skull.update(positions.subarray(split), false);
  state.timings.update = performance.now() - start;
  draw();
  const end = performance.now();
  state.timings.path = path;
  state.timings.total = state.unshownSince === null ? null : end - state.unshownSince;
  state.timings.end = end;
  state.unshownSince = null;
  state.moves += 1;
  clearTimeout(state.normalsTimer);
  state.normalsTimer = setTimeout(refreshNormals, 200);
}

// Smooth vertex normals for the shown positions once the sliders rest.
function refreshNormals() {
  if (!state.positions) return;
  const split = 3 * state.info.n_skin;
  state.skin.update(state.positions.subarray(0, split));
  state.skull.update(state.positions.subarray(split));
  draw();
}

// The request the current coordinates need (latest wins: at most one in flight).
function request() {
  if (state.inFlight) { state.pending = true; return; }
  state.inFlight = true;
  state.pending = false;
  const moved = state.lastMoved;
  const parameters = { c_skull: state.c_skull.slice(), c_fstt: state.c_fstt.slice() };
  const key = moved ? lineKey(moved.mode, moved.index) : null;
  const path = moved ? "/api/direction" : "/api/evaluate";
  const body = JSON.stringify(moved ? Object.assign({ mode: moved.mode, index: moved.index },
    parameters) : parameters);
  const start = performance.now();
  let evaluated = null, failed = false;
  api(path, { method: "POST", body, headers: { "content-type": "application/json" } })
    .then(async (response) => {
      state.lastEvalSeconds = Number(response.headers.get("x-eval-seconds"));
      state.lastEvalPath = response.headers.get("x-eval-path");
      const values = new Float32Array(await response.arrayBuffer());
      state.timings.fetch = performance.now() - start;
      state.timings.positions = 0;
      if (moved) {
        const n = values.length / 2;
        Object.assign(line, { key, mode: moved.mode, index: moved.index,
          c0: parameters[moved.mode === "skull" ? "c_skull" : "c_fstt"][moved.index],
          base: values.subarray(0, n), derivative: values.subarray(n) });
      } else {
        evaluated = values;
      }
    })
    .catch((e) => { failed = true; report(e.message); })
    .finally(() => {
      state.inFlight = false;
      if (failed) {
        state.pending = false;
        state.unshownSince = null;
      } else if (evaluated && !state.pending) {
        showPositions(evaluated, "request");
      } else if (state.unshownSince !== null) {
        state.pending = false;
        update(state.unshownSince, "request");
      }
      updateCommand();
      if (!state.inFlight) resolveWaiters();
    });
}

function resolveWaiters() {
  state.waiters.splice(0).forEach((resolve) => resolve());
}

// A promise resolved once no request is in flight and the last change is drawn (a draw
// still waiting for its animation frame is made at once).
function idle() {
  return new Promise((resolve) => {
    if (!state.inFlight && !state.extraInFlight && state.unshownSince === null) {
      if (state.drawQueued) draw();
      resolve();
      return;
    }
    state.waiters.push(resolve);
  });
}

// ---- controls ----
function shellQuote(text) {
  return /^[\w@%+=:,./-]+$/.test(text) ? text : "'" + text.replace(/'/g, "'\\''") + "'";
}

function formatList(values) {
  return values.map((v) => Number(v.toFixed(3)).toString()).join(",");
}

function commandLine() {
  const parts = ["cranio", "instance", "--model", shellQuote(state.info.model)];
  if (state.c_skull.some((v) => v !== 0)) parts.push("--skull-sigma", formatList(state.c_skull));
  if (state.c_fstt.some((v) => v !== 0)) parts.push("--fstt-sigma", formatList(state.c_fstt));
  parts.push("--out", "instance");
  return parts.join(" ");
}

// The download URL of the current skull or skin (`part`) as PLY.
function meshUrl(part) {
  const query = new URLSearchParams({ part, c_skull: state.c_skull.join(","),
    c_fstt: state.c_fstt.join(","), token: TOKEN });
  return "/api/mesh.ply?" + query.toString();
}

function download(url, name) {
  const link = document.createElement("a");
  link.href = url;
  link.download = name;
  document.body.appendChild(link);
  link.click();
  link.remove();
}

// Draws and reads the canvas in one task (the drawing buffer is not preserved after it).
function saveScreenshot() {
  draw();
  canvas.toBlob((blob) => {
    const url = URL.createObjectURL(blob);
    download(url, "cranio-view.png");
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  }, "image/png");
}

function updateCommand() {
  if (state.info) control("command").textContent = commandLine();
}

// One row per coordinate: range, number and reset, all writing `values[index]`.
function sliderRow(container, kind, values, index, maxSigma) {
  const row = document.createElement("div");
  row.className = "slider";
  row.id = `${kind}-${index}`;
  row.innerHTML = `<span>${index + 1}</span>` +
    `<input type="range" min="${-SLIDER_RANGE}" max="${SLIDER_RANGE}" step="0.01" value="0" ` +
    `aria-label="${kind} coordinate ${index + 1}">` +
    `<input type="number" min="${-maxSigma}" max="${maxSigma}" step="0.1" value="0" ` +
    `aria-label="${kind} coordinate ${index + 1} (σ)">` +
    `<button type="button" title="reset">↺</button>`;
  const [range, number] = row.querySelectorAll("input");
  const set = (value, source, event) => {
    if (!Number.isFinite(value)) return;
    value = Math.max(-maxSigma, Math.min(maxSigma, value));
    values[index] = value;
    if (source !== range) range.value = String(value);
    if (source !== number) number.value = String(Number(value.toFixed(3)));
    state.lastMoved = { mode: kind, index };
    const now = performance.now();
    state.timings.input = event.timeStamp ? now - event.timeStamp : 0;
    update(event.timeStamp || now);
  };
  range.addEventListener("input", (e) => set(Number(range.value), range, e));
  number.addEventListener("change", (e) => set(Number(number.value), number, e));
  row.querySelector("button").addEventListener("click", (e) => set(0, null, e));
  row.setValue = (value) => {
    values[index] = value;
    range.value = String(value);
    number.value = String(Number(value.toFixed(3)));
  };
  container.appendChild(row);
  return row;
}

function gaussian() {
  let u = 0;
  while (u === 0) u = Math.random();
  return Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * Math.random());
}

function setupControls(info) {
  control("model-name").textContent = `${info.model} — ${info.n_skin} skin, ${info.n_skull} ` +
    `skull vertices, ${info.r_skull} × ${info.r_fstt} modes`;
  state.c_skull = new Array(info.skull_coordinates).fill(0);
  state.c_fstt = new Array(info.fstt_coordinates).fill(0);
  const skullRows = state.c_skull.map((_, i) =>
    sliderRow(control("skull-sliders"), "skull", state.c_skull, i, info.max_sigma));
  const fsttRows = state.c_fstt.map((_, i) =>
    sliderRow(control("fstt-sliders"), "fstt", state.c_fstt, i, info.max_sigma));
  control("reset-all").addEventListener("click", () => {
    skullRows.concat(fsttRows).forEach((row) => row.setValue(0));
    state.lastMoved = null;
    update(performance.now());
  });
  control("random-face").addEventListener("click", () => {
    fsttRows.forEach((row) => row.setValue(Math.max(-2.5, Math.min(2.5, gaussian()))));
    state.lastMoved = null;
    update(performance.now());
  });
  control("copy-command").addEventListener("click", () => {
    const text = commandLine();
    control("command").textContent = text;
    if (navigator.clipboard) {
      navigator.clipboard.writeText(text).catch(() => {
        document.getElementById("status").textContent = "select the line above to copy it";
      });
    }
  });
  control("download-skull").addEventListener("click", () => download(meshUrl("skull"), "skull.ply"));
  control("download-skin").addEventListener("click", () => download(meshUrl("skin"), "skin.ply"));
  control("screenshot").addEventListener("click", saveScreenshot);
  for (const id of ["show-skull", "show-skin", "wireframe", "skin-opacity"]) {
    control(id).addEventListener("input", requestDraw);
  }
  document.querySelectorAll("[data-view]").forEach((button) =>
    button.addEventListener("click", () => setView(button.dataset.view)));
}

// ---- mouse and touch: one pointer turns (shift or right button pans), two pinch and pan ----
const pointers = new Map();
function setupNavigation() {
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    pointers.set(e.pointerId, { x: e.clientX, y: e.clientY, pan: e.button !== 0 || e.shiftKey });
  });
  const release = (e) => pointers.delete(e.pointerId);
  canvas.addEventListener("pointerup", release);
  canvas.addEventListener("pointercancel", release);
  canvas.addEventListener("pointermove", (e) => {
    const p = pointers.get(e.pointerId);
    if (!p) return;
    const dx = e.clientX - p.x, dy = e.clientY - p.y;
    const scale = camera.distance / canvas.clientHeight;
    if (pointers.size === 1 && !p.pan) {
      camera.yaw -= dx * 0.008;
      camera.pitch = Math.max(-1.55, Math.min(1.55, camera.pitch + dy * 0.008));
    } else if (pointers.size === 1) {
      pan(dx * scale, dy * scale);
    } else {
      const [a, b] = [...pointers.values()];
      const before = Math.hypot(a.x - b.x, a.y - b.y);
      p.x = e.clientX; p.y = e.clientY;
      const after = Math.hypot(a.x - b.x, a.y - b.y);
      if (before > 0 && after > 0) zoom(before / after);
      pan(0.5 * dx * scale, 0.5 * dy * scale);
    }
    p.x = e.clientX; p.y = e.clientY;
    requestDraw();
  });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    zoom(Math.exp(e.deltaY * 0.001));
    requestDraw();
  }, { passive: false });
}

function pan(dx, dy) {
  const { right, up } = eyeBasis();
  camera.target = camera.target.map((t, i) => t - dx * right[i] + dy * up[i]);
}

function zoom(factor) {
  camera.distance = Math.max(0.1 * camera.radius, Math.min(20 * camera.radius, camera.distance * factor));
}

function frameModel(positions) {
  const min = [Infinity, Infinity, Infinity], max = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < positions.length; i += 3) {
    for (let k = 0; k < 3; k++) {
      min[k] = Math.min(min[k], positions[i + k]);
      max[k] = Math.max(max[k], positions[i + k]);
    }
  }
  camera.home = min.map((m, k) => 0.5 * (m + max[k]));
  camera.radius = Math.max(1e-3, 0.5 * Math.hypot(max[0] - min[0], max[1] - min[1], max[2] - min[2]));
  setView("front");
}

async function start() {
  // `&antialias=0` in the URL turns multisampling off (cheaper on software renderers).
  const antialias = new URLSearchParams(location.search).get("antialias") !== "0";
  const gl = canvas.getContext("webgl2", { antialias });
  if (!gl) throw new Error("this browser has no WebGL2");
  state.gl = gl;
  state.program = program(gl);
  const info = await (await api("/api/model")).json();
  state.info = info;
  const faces = new Uint32Array(await (await api("/api/faces")).arrayBuffer());
  state.skin = new Mesh(gl, faces.subarray(0, 3 * info.skin_faces), info.n_skin);
  state.skull = new Mesh(gl, faces.subarray(3 * info.skin_faces), info.n_skull);
  setupControls(info);
  setupNavigation();
  setupUpload();
  control("show-scan").addEventListener("input", requestDraw);
  document.querySelectorAll("input[name=mode]").forEach((radio) =>
    radio.addEventListener("change", () => setMode(radio.value)));
  update(performance.now());
  await idle();
  frameModel(state.positions);
  if (info.has_reconstruction) {
    await loadReconstruction();
    setMode("reconstruction");
  }
  await idle();
}

// After every script of the page has run (reconstruction.js defines the reconstruction mode).
const ready = new Promise((resolve) => document.addEventListener("DOMContentLoaded", resolve))
  .then(start)
  .catch((e) => { report(e.message); throw e; });

window.cranioViewer = {
  ready,
  idle,
  errors,
  get frames() { return state.frames; },
  get lastEvalSeconds() { return state.lastEvalSeconds; },
  get lastEvalPath() { return state.lastEvalPath; },
  // The last shown change's timings (see `state.timings`) and the number of changes shown.
  get timings() { return Object.assign({}, state.timings); },
  get moves() { return state.moves; },
  positions: () => (state.positions ? Array.from(state.positions) : null),
  // The shown positions themselves (a Float32Array, skin then skull; read, do not change).
  positionsView: () => state.positions,
  parameters: () => ({ c_skull: state.c_skull.slice(), c_fstt: state.c_fstt.slice() }),
  commandLine: () => commandLine(),
  meshUrl,
  lastFit: () => lastFit,
  // The current positions of the reconstruction's first mesh of `role` (scan, skull, skin).
  reconstructionPositions: (role) => {
    const m = recon.meshes.find((r) => r.role === role);
    return m ? Array.from(m.positions) : null;
  },
  reconstruction: () => ({
    active: recon.active,
    shown: recon.meshes[recon.selected] ? recon.meshes[recon.selected].name : null,
    figures: control("reconstruction-figures").textContent,
    // The colour mode, the smallest and largest value over the meshes, and the bar's text.
    colorMode: control("color-mode").value,
    weightChange: Number(control("weight-change").value),
    colorRange: recon.colorRange || null,
    colorBar: control("colorbar").hidden ? null
      : control("colorbar-ticks").textContent + " | " + control("colorbar-label").textContent,
  }),
};
