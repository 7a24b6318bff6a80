// The live page of `styledem watch --serve`: a hillshade and a WebGL view of
// one exported heightfield, the build's status, brush and sketch strokes
// painted into the graph file, and sliders for its parameters. Everything it
// shows comes from /api/state and /api/view; every change it makes is a POST
// that the server turns into an edit of the graph file, which the watcher
// then rebuilds. `window.styledem` exposes what tests and benchmarks wait on.
'use strict';

const $ = (id) => document.getElementById(id);
const S = (window.styledem = {
  version: -1, ready: false, imageUpdates: 0, imageDigest: '', lastImageAt: 0,
  glReady: false, strokesSent: 0, lastError: '',
});

let state = null;   // the last /api/state
let view = null;    // the shown view's description
let heights = null; // its Float32Array
const hill = $('hill');
const overlay = $('overlay');

// --- colours and shading (as the Export previews: io/preview.rs) ---------
const RAMP = [[0.0, [52, 110, 70]], [0.2, [110, 150, 80]], [0.4, [200, 190, 120]],
  [0.6, [170, 125, 80]], [0.8, [135, 110, 95]], [1.0, [245, 245, 245]]];
function ramp(t) {
  t = Math.min(1, Math.max(0, t));
  for (let i = 1; i < RAMP.length; i++) {
    const [a, ca] = RAMP[i - 1], [b, cb] = RAMP[i];
    if (t <= b) {
      const f = (t - a) / (b - a);
      return [0, 1, 2].map((k) => ca[k] + (cb[k] - ca[k]) * f);
    }
  }
  return RAMP[RAMP.length - 1][1];
}

// Multidirectional hillshade (four azimuths, each weighted by how square it
// stands to the slope's aspect), written without trigonometry per cell:
// with g the gradient's length, cos(slope) = 1/√(1+g²), sin(slope) = g/√(1+g²),
// and the aspect's sine and cosine are the gradient's components over g.
function shade(h, w, ht, cell) {
  const out = new Float32Array(w * ht);
  const zen = (45 * Math.PI) / 180, cz = Math.cos(zen), sz = Math.sin(zen);
  const at = (x, y) => {
    x = Math.min(w - 1, Math.max(0, x)); y = Math.min(ht - 1, Math.max(0, y));
    const v = h[y * w + x];
    return Number.isNaN(v) ? 0 : v;
  };
  const azs = [225, 270, 315, 360].map((a) => (a * Math.PI) / 180);
  const caz = azs.map(Math.cos), saz = azs.map(Math.sin);
  for (let y = 0; y < ht; y++) {
    for (let x = 0; x < w; x++) {
      const a = at(x - 1, y - 1), b = at(x, y - 1), c = at(x + 1, y - 1);
      const d = at(x - 1, y), f = at(x + 1, y);
      const g = at(x - 1, y + 1), hh = at(x, y + 1), i = at(x + 1, y + 1);
      const gx = (c + 2 * f + i - (a + 2 * d + g)) / (8 * cell);
      const gy = (a + 2 * b + c - (g + 2 * hh + i)) / (8 * cell);
      const g2 = gx * gx + gy * gy, gl = Math.sqrt(g2), inv = 1 / Math.sqrt(1 + g2);
      const cs = inv, ss = gl * inv;
      // aspect = atan2(−gx, −gy): its sine and cosine (north when flat).
      const sa = gl > 0 ? -gx / gl : 0, ca = gl > 0 ? -gy / gl : 1;
      let sum = 0, wsum = 0;
      for (let k = 0; k < 4; k++) {
        const sin = sa * caz[k] - ca * saz[k], cos = caz[k] * ca + saz[k] * sa;
        const wt = sin * sin + 1e-3;
        sum += wt * Math.max(0, cz * cs + sz * ss * cos);
        wsum += wt;
      }
      out[y * w + x] = sum / wsum;
    }
  }
  return out;
}

// The colour ramp at 1024 steps (RGB, 0–255).
const RAMP_LUT = (() => {
  const lut = new Float32Array(1024 * 3);
  for (let k = 0; k < 1024; k++) lut.set(ramp(k / 1023), 3 * k);
  return lut;
})();

function drawHill() {
  const { width: w, height: h, min, max, cell_size } = view;
  hill.width = w; hill.height = h;
  const side = 512 / Math.max(w, h);
  for (const c of [hill, overlay]) {
    c.style.width = `${Math.round(w * side)}px`;
    c.style.height = `${Math.round(h * side)}px`;
  }
  overlay.width = Math.round(w * side); overlay.height = Math.round(h * side);
  const sh = shade(heights, w, h, cell_size);
  const img = new ImageData(w, h);
  const px = img.data;
  const range = Math.max(1e-6, max - min);
  for (let k = 0; k < w * h; k++) {
    const v = heights[k];
    if (Number.isNaN(v)) {
      px[4 * k] = px[4 * k + 1] = px[4 * k + 2] = 40;
    } else {
      const j = 3 * Math.round(Math.min(1, Math.max(0, (v - min) / range)) * 1023);
      const s = 0.25 + 0.85 * sh[k];
      px[4 * k] = RAMP_LUT[j] * s; px[4 * k + 1] = RAMP_LUT[j + 1] * s; px[4 * k + 2] = RAMP_LUT[j + 2] * s;
    }
    px[4 * k + 3] = 255;
  }
  hill.getContext('2d').putImageData(img, 0, 0);
  clearOverlay();
}

// --- the 3D view (WebGL2, a few hundred lines instead of a library) -------
const glCanvas = $('gl');
const gl = glCanvas.getContext('webgl2', { preserveDrawingBuffer: true });
let mesh = null;
const cam = { yaw: 0.6, pitch: 0.7, dist: 1.5 };

const VS = `#version 300 es
in vec3 pos; in vec3 nrm; in vec3 col;
uniform mat4 mvp; out vec3 vN; out vec3 vC;
void main() { gl_Position = mvp * vec4(pos, 1.0); vN = nrm; vC = col; }`;
const FS = `#version 300 es
precision mediump float; in vec3 vN; in vec3 vC; out vec4 o;
void main() {
  vec3 l = normalize(vec3(-0.5, 0.8, -0.4));
  float d = max(dot(normalize(vN), l), 0.0);
  o = vec4(vC * (0.3 + 0.8 * d), 1.0);
}`;
let prog = null;
function compile() {
  const sh = (type, src) => {
    const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
    if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
    return s;
  };
  prog = gl.createProgram();
  gl.attachShader(prog, sh(gl.VERTEX_SHADER, VS));
  gl.attachShader(prog, sh(gl.FRAGMENT_SHADER, FS));
  gl.linkProgram(prog);
}

function buildMesh() {
  const { width: W, height: H, min, max, cell_size } = view;
  const step = Math.max(1, Math.ceil(Math.max(W, H) / 256));
  const w = Math.floor((W - 1) / step) + 1, h = Math.floor((H - 1) / step) + 1;
  const exag = Number($('exag').value);
  const extent = Math.max(W, H) * cell_size; // metres across the longer side
  const mid = (min + max) / 2, range = Math.max(1e-6, max - min);
  const pos = new Float32Array(w * h * 3), col = new Float32Array(w * h * 3);
  const hAt = (i, j) => {
    const v = heights[Math.min(H - 1, j * step) * W + Math.min(W - 1, i * step)];
    return Number.isNaN(v) ? min : v;
  };
  for (let j = 0; j < h; j++) {
    for (let i = 0; i < w; i++) {
      const k = j * w + i, v = hAt(i, j);
      pos[3 * k] = ((i * step) * cell_size - (W * cell_size) / 2) / extent;
      pos[3 * k + 1] = ((v - mid) / extent) * exag;
      pos[3 * k + 2] = ((j * step) * cell_size - (H * cell_size) / 2) / extent;
      const c = ramp((v - min) / range);
      col.set([c[0] / 255, c[1] / 255, c[2] / 255], 3 * k);
    }
  }
  const nrm = new Float32Array(w * h * 3);
  for (let j = 0; j < h; j++) {
    for (let i = 0; i < w; i++) {
      const p = (a, b) => pos[3 * (Math.min(h - 1, Math.max(0, b)) * w + Math.min(w - 1, Math.max(0, a))) + 1];
      const dx = (p(i + 1, j) - p(i - 1, j)) / (2 * step * cell_size / extent);
      const dz = (p(i, j + 1) - p(i, j - 1)) / (2 * step * cell_size / extent);
      const n = [-dx, 1, -dz], l = Math.hypot(...n);
      nrm.set(n.map((c) => c / l), 3 * (j * w + i));
    }
  }
  const idx = new Uint32Array((w - 1) * (h - 1) * 6);
  let q = 0;
  for (let j = 0; j < h - 1; j++) {
    for (let i = 0; i < w - 1; i++) {
      const a = j * w + i, b = a + 1, c = a + w, d = c + 1;
      idx.set([a, c, b, b, c, d], q); q += 6;
    }
  }
  if (mesh) for (const b of mesh.buffers) gl.deleteBuffer(b);
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const buffers = [];
  for (const [name, data] of [['pos', pos], ['nrm', nrm], ['col', col]]) {
    const b = gl.createBuffer(); buffers.push(b);
    gl.bindBuffer(gl.ARRAY_BUFFER, b); gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
    const loc = gl.getAttribLocation(prog, name);
    gl.enableVertexAttribArray(loc); gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 0, 0);
  }
  const ib = gl.createBuffer(); buffers.push(ib);
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ib); gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, idx, gl.STATIC_DRAW);
  mesh = { vao, buffers, count: idx.length };
}

function mul(a, b) {
  const o = new Float32Array(16);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) {
    let s = 0;
    for (let k = 0; k < 4; k++) s += a[k * 4 + r] * b[c * 4 + k];
    o[c * 4 + r] = s;
  }
  return o;
}
function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return new Float32Array([f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0]);
}
function lookAt(eye, at, up) {
  const sub = (a, b) => a.map((v, i) => v - b[i]);
  const norm = (a) => { const l = Math.hypot(...a); return a.map((v) => v / l); };
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const z = norm(sub(eye, at)), x = norm(cross(up, z)), y = cross(z, x);
  return new Float32Array([x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1]);
}

function drawGl() {
  if (!gl || !mesh) return;
  gl.viewport(0, 0, glCanvas.width, glCanvas.height);
  gl.clearColor(0.07, 0.07, 0.08, 1); gl.enable(gl.DEPTH_TEST);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  const eye = [cam.dist * Math.cos(cam.pitch) * Math.sin(cam.yaw), cam.dist * Math.sin(cam.pitch),
    cam.dist * Math.cos(cam.pitch) * Math.cos(cam.yaw)];
  const mvp = mul(perspective(0.8, glCanvas.width / glCanvas.height, 0.01, 20), lookAt(eye, [0, 0, 0], [0, 1, 0]));
  gl.useProgram(prog);
  gl.uniformMatrix4fv(gl.getUniformLocation(prog, 'mvp'), false, mvp);
  gl.bindVertexArray(mesh.vao);
  gl.drawElements(gl.TRIANGLES, mesh.count, gl.UNSIGNED_INT, 0);
  S.glReady = true;
}

if (gl) {
  compile();
  let drag = null;
  glCanvas.addEventListener('pointerdown', (e) => { drag = [e.clientX, e.clientY]; glCanvas.setPointerCapture(e.pointerId); });
  glCanvas.addEventListener('pointerup', () => { drag = null; });
  glCanvas.addEventListener('pointermove', (e) => {
    if (!drag) return;
    cam.yaw -= (e.clientX - drag[0]) * 0.01;
    cam.pitch = Math.min(1.5, Math.max(0.05, cam.pitch + (e.clientY - drag[1]) * 0.01));
    drag = [e.clientX, e.clientY];
    requestAnimationFrame(drawGl);
  });
  glCanvas.addEventListener('wheel', (e) => {
    e.preventDefault();
    cam.dist = Math.min(8, Math.max(0.3, cam.dist * Math.exp(e.deltaY * 0.001)));
    requestAnimationFrame(drawGl);
  }, { passive: false });
} else {
  S.lastError = 'WebGL2 is not available: no 3D view';
}
$('exag').addEventListener('input', () => { if (view) { buildMesh(); drawGl(); } });

// --- status, selectors, parameters ---------------------------------------
function showStatus(st) {
  const el = $('status');
  el.className = st.state === 'failed' ? 'failed' : '';
  if (st.state === 'built') {
    const p = (st.patches || []).map((t) => `${t.node}: ${t.computed} of ${t.computed + t.cached} patches computed`);
    el.textContent = `built: ${st.computed} computed, ${st.cached} cached, ${Math.round(st.ms)} ms` + (p.length ? ` · ${p.join(', ')}` : '');
  } else if (st.state === 'failed') {
    const at = st.line ? `${st.file}:${st.line}:${st.column}: ` : `${st.file}: `;
    el.textContent = `${at}${st.message}${st.help ? ` (${st.help})` : ''} — the last good views are kept`;
  } else {
    el.textContent = st.state;
  }
}

function fillSelect(sel, items, keep) {
  const old = keep ? sel.value : null;
  sel.replaceChildren(...items.map((v) => { const o = document.createElement('option'); o.value = o.textContent = v; return o; }));
  if (old && items.includes(old)) sel.value = old;
}

function paintable() {
  return (state?.editable || []).filter((e) => view && e.views.includes(view.name));
}

function updatePaint() {
  const nodes = paintable();
  fillSelect($('node'), nodes.map((e) => e.node), true);
  const e = nodes.find((n) => n.node === $('node').value);
  const sketch = e?.kind === 'Sketch';
  fillSelect($('tool'), sketch ? e.tools : ['brush'], true);
  $('toolrow').style.display = sketch ? '' : 'none';
  $('elevrow').style.display = sketch ? '' : 'none';
  $('painthint').textContent = !e ? 'No node of this view takes strokes.'
    : sketch ? 'Drag a ridge or valley, click a peak or basin; each stroke is written into the graph file.'
      : 'Click for a circle, drag for a stroke; each stroke is written into the graph file.';
}

function updateParams() {
  const box = $('params');
  const focused = document.activeElement?.dataset?.key;
  if (focused) return; // do not move a slider under the user's hand
  box.replaceChildren(...(state.params || []).map((p) => {
    const label = document.createElement('label');
    const input = document.createElement('input');
    const shown = document.createElement('span');
    Object.assign(input, { type: 'range', min: p.min, max: p.max, step: p.step, value: p.value ?? p.min });
    input.dataset.key = `${p.node}.${p.field}`;
    const fmt = (v) => (p.integer ? String(Math.round(v)) : Number(v).toFixed(2));
    shown.textContent = p.value === null ? 'default' : fmt(p.value);
    input.addEventListener('input', () => { shown.textContent = fmt(input.value); });
    input.addEventListener('change', () => { input.blur(); post('/api/param', { node: p.node, field: p.field, value: Number(input.value) }); });
    label.append(`${p.node}.${p.field}`, input, shown);
    return label;
  }));
  if (!state.params?.length) box.textContent = 'none in this graph';
}

async function post(url, body) {
  const r = await fetch(url, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body) });
  const j = await r.json().catch(() => ({ ok: false, message: `HTTP ${r.status}` }));
  if (!j.ok) {
    S.lastError = j.message;
    const el = $('status'); el.className = 'failed'; el.textContent = j.message;
  }
  return j.ok;
}

// Where the time of the last update went (ms), for the benchmark.
S.timing = {};
async function refresh(pushed) {
  const t0 = performance.now();
  const st = pushed || (await (await fetch('/api/state')).json());
  const t1 = performance.now();
  state = st;
  $('graph').textContent = st.graph || '';
  showStatus(st.status);
  fillSelect($('view'), st.views.map((v) => v.name), true);
  const info = st.views.find((v) => v.name === $('view').value);
  if (info && (!view || info.name !== view.name || info.digest !== view.digest)) {
    const buf = await (await fetch(`/api/view?name=${encodeURIComponent(info.name)}`)).arrayBuffer();
    const t2 = performance.now();
    heights = new Float32Array(buf);
    view = info;
    drawHill();
    const t3 = performance.now();
    if (gl) { buildMesh(); drawGl(); }
    const t4 = performance.now();
    $('viewinfo').textContent = `${info.full_width}×${info.full_height} cells, ${Math.round(info.min)}–${Math.round(info.max)} m`;
    S.imageUpdates++; S.imageDigest = info.digest; S.lastImageAt = performance.now();
    S.timing = { state: t1 - t0, view: t2 - t1, hillshade: t3 - t2, gl: t4 - t3 };
  }
  updatePaint();
  updateParams();
  S.version = st.version;
  S.ready = !!view;
}

$('view').addEventListener('change', () => { view = null; refresh().catch((err) => { S.lastError = String(err); }); });
$('node').addEventListener('change', updatePaint);

// --- painting --------------------------------------------------------------
let pts = null;
function clearOverlay() { overlay.getContext('2d').clearRect(0, 0, overlay.width, overlay.height); }
function norm(e) {
  const r = overlay.getBoundingClientRect();
  return [(e.clientX - r.left) / r.width, (e.clientY - r.top) / r.height];
}
function drawStroke() {
  const c = overlay.getContext('2d');
  clearOverlay();
  const rad = (Number($('radius').value) / 100) * overlay.width;
  c.strokeStyle = 'rgba(255,255,255,0.8)'; c.fillStyle = 'rgba(255,255,255,0.25)';
  c.lineWidth = 2 * rad; c.lineCap = c.lineJoin = 'round';
  c.beginPath();
  pts.forEach(([x, y], i) => (i ? c.lineTo : c.moveTo).call(c, x * overlay.width, y * overlay.height));
  if (pts.length === 1) { c.arc(pts[0][0] * overlay.width, pts[0][1] * overlay.height, rad, 0, 2 * Math.PI); c.fill(); } else {
    c.strokeStyle = 'rgba(255,255,255,0.35)'; c.stroke();
  }
}
overlay.addEventListener('pointerdown', (e) => {
  if (!view || !$('node').value) return;
  overlay.setPointerCapture(e.pointerId);
  pts = [norm(e)];
  drawStroke();
});
overlay.addEventListener('pointermove', (e) => {
  if (!pts) return;
  const p = norm(e), q = pts[pts.length - 1];
  if (Math.hypot(p[0] - q[0], p[1] - q[1]) > 0.004) { pts.push(p); drawStroke(); }
});
overlay.addEventListener('pointerup', async () => {
  if (!pts) return;
  const stroke = pts; pts = null;
  const e = paintable().find((n) => n.node === $('node').value);
  let tool = $('tool').value;
  const dragged = stroke.length > 1;
  if (e.kind === 'MaskBlend') tool = dragged ? 'polyline' : 'circle';
  if ((tool === 'ridge' || tool === 'valley') && !dragged) { clearOverlay(); return; }
  const points = tool === 'peak' || tool === 'basin' || tool === 'circle' ? [stroke[0]] : stroke.slice(0, 512);
  S.strokesSent++;
  S.strokeSentAt = performance.now();
  await post('/api/stroke', {
    node: e.node, view: view.name, tool, points,
    radius: Number($('radius').value) / 100, falloff: Number($('falloff').value) / 100,
    elevation: Number($('elev').value),
  });
  if (!pts) clearOverlay();
});

// --- live updates ------------------------------------------------------------
const events = new EventSource('/api/events');
events.addEventListener('build', (e) => { S.lastEventAt = performance.now(); refresh(JSON.parse(e.data).state).catch((err) => { S.lastError = String(err); }); });
events.onerror = () => { $('status').textContent = 'disconnected from styledem watch; retrying…'; };
refresh().catch((err) => { S.lastError = String(err); });
