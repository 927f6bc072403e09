// SPDX-License-Identifier: MIT
// panoptic3d viewer: shows the PLY layers embedded in the page (base64 little-endian buffers) with
// three.js. Runs from file:// without network: three.js is embedded too and imported from a Blob.
// Camera space of the data: x right, y down, z forward (metres).

const data = JSON.parse(document.getElementById('p3d-data').textContent);
const errorsBox = document.getElementById('errors');
const status = { ready: false, errors: [], mode: 'semantic', layers: [] };
window.p3dViewer = status;

function reportError(message) {
  status.errors.push(message);
  const line = document.createElement('div');
  line.className = 'error';
  line.textContent = message;
  errorsBox.appendChild(line);
  errorsBox.hidden = false;
}

window.addEventListener('error', (e) => reportError('viewer error: ' + e.message));
window.addEventListener('unhandledrejection', (e) => reportError('viewer error: ' + (e.reason && e.reason.message || e.reason)));

function decode(b64, Type) {
  if (!b64) return null;
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; ++i) bytes[i] = bin.charCodeAt(i);
  if (bytes.length % Type.BYTES_PER_ELEMENT !== 0) throw new Error('buffer size ' + bytes.length + ' is not a multiple of ' + Type.BYTES_PER_ELEMENT);
  return new Type(bytes.buffer);
}

// Same colours as src/core/labels.cpp.
function instanceColor(id) {
  if (id === 0) return [128, 128, 128];
  const x = id * 0.618033988749895;
  const hue = x - Math.floor(x);
  const h6 = hue * 6, sector = Math.floor(h6) % 6, f = h6 - Math.floor(h6);
  const v = 0.95, s = 0.75, p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  const rgb = [[v, t, p], [q, v, p], [p, v, t], [p, q, v], [t, p, v], [v, p, q]][sector];
  return rgb.map((c) => Math.floor(c * 255));
}
function classColor(c) {
  return (c >= 0 && c < data.palette.length) ? data.palette[c] : [255, 0, 255];
}
const isThing = (c) => c >= 1 && c <= 9;

// Validates a layer's buffers; returns an error message or null.
function checkLayer(layer) {
  const n = layer.count;
  if (layer.positions.length !== 3 * n) return `${layer.name}: ${layer.positions.length / 3} positions for ${n} vertices`;
  for (let i = 0; i < layer.positions.length; ++i)
    if (!Number.isFinite(layer.positions[i])) return `${layer.name}: non-finite position at vertex ${Math.floor(i / 3)}`;
  if (layer.colors && layer.colors.length !== 3 * n) return `${layer.name}: ${layer.colors.length / 3} colours for ${n} vertices`;
  if (layer.semantic && layer.semantic.length !== n) return `${layer.name}: ${layer.semantic.length} labels for ${n} vertices`;
  if (layer.instance && layer.instance.length !== n) return `${layer.name}: ${layer.instance.length} instance ids for ${n} vertices`;
  if (layer.faces) {
    if (layer.faces.length % 3 !== 0) return `${layer.name}: face index count ${layer.faces.length} is not a multiple of 3`;
    for (let i = 0; i < layer.faces.length; ++i)
      if (layer.faces[i] >= n) return `${layer.name}: face ${Math.floor(i / 3)} uses vertex ${layer.faces[i]} of ${n}`;
  }
  return null;
}

function colorsFor(layer, mode, highlight) {
  const n = layer.count, out = new Float32Array(3 * n);
  for (let i = 0; i < n; ++i) {
    const sem = layer.semantic ? layer.semantic[i] : 0;
    const ins = layer.instance ? layer.instance[i] : 0;
    let c;
    // Layers without labels (e.g. a back-projected depth cloud) keep their own colours.
    if (mode === 'rgb' || (!layer.semantic && !layer.instance)) c = layer.colors ? [layer.colors[3 * i], layer.colors[3 * i + 1], layer.colors[3 * i + 2]] : [200, 200, 200];
    else if (mode === 'semantic') c = classColor(sem);
    else if (mode === 'instance') c = instanceColor(ins);
    else c = (isThing(sem) && ins !== 0) ? instanceColor(ins) : classColor(sem);  // panoptic
    let k = 1 / 255;
    if (highlight !== null && !(ins === highlight.id && layer.name === highlight.layer)) k *= 0.18;
    out[3 * i] = c[0] * k; out[3 * i + 1] = c[1] * k; out[3 * i + 2] = c[2] * k;
  }
  return out;
}

function buildLegend(layers) {
  const present = new Map();
  for (const l of layers) if (l.semantic) for (const s of l.semantic) present.set(s, (present.get(s) || 0) + 1);
  const legend = document.getElementById('legend');
  legend.innerHTML = '';
  for (const c of [...present.keys()].sort((a, b) => a - b)) {
    const row = document.createElement('div');
    row.className = 'legend-row';
    row.dataset.classId = c;
    const sw = document.createElement('span');
    sw.className = 'swatch';
    sw.style.background = `rgb(${classColor(c).join(',')})`;
    const name = (c >= 0 && c < data.class_names.length) ? data.class_names[c] : 'unknown';
    row.append(sw, document.createTextNode(`${c} ${name}`));
    legend.appendChild(row);
  }
}

function instanceTable(layer) {
  const counts = new Map();
  if (!layer.instance) return [];
  for (let i = 0; i < layer.count; ++i) {
    const id = layer.instance[i];
    if (id === 0) continue;
    let e = counts.get(id);
    if (!e) { e = { id, classes: new Map(), vertices: 0 }; counts.set(id, e); }
    e.vertices++;
    const s = layer.semantic ? layer.semantic[i] : 0;
    e.classes.set(s, (e.classes.get(s) || 0) + 1);
  }
  return [...counts.values()].sort((a, b) => a.id - b.id).map((e) => {
    let best = 0, cls = 0;
    for (const [c, k] of e.classes) if (k > best || (k === best && c < cls)) { best = k; cls = c; }
    return { layer: layer.name, id: e.id, semantic: cls, vertices: e.vertices };
  });
}

async function main() {
  const src = document.getElementById('three-src').textContent;
  const THREE = await import(URL.createObjectURL(new Blob([src], { type: 'text/javascript' })));

  const layers = [];
  for (const entry of data.layers) {
    if (entry.error) { reportError(entry.error); continue; }
    try {
      const layer = {
        name: entry.name, count: entry.count,
        positions: decode(entry.positions, Float32Array), colors: decode(entry.colors, Uint8Array),
        semantic: decode(entry.semantic, Int32Array), instance: decode(entry.instance, Int32Array),
        faces: decode(entry.faces, Uint32Array),
      };
      const problem = checkLayer(layer);
      if (problem) { reportError(problem); continue; }
      layers.push(layer);
    } catch (e) {
      reportError(`${entry.name}: ${e.message}`);
    }
  }
  status.layers = layers.map((l) => ({ name: l.name, vertices: l.count, faces: l.faces ? l.faces.length / 3 : 0 }));

  // Ground truth vs prediction side by side when both are present.
  const isGt = (l) => /^gt[_-]/.test(l.name), isPred = (l) => /^pred/.test(l.name);
  const sideBySide = layers.some(isGt) && layers.some(isPred);
  status.sideBySide = sideBySide;
  const container = document.getElementById('view');
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  container.appendChild(renderer.domElement);
  const scenes = sideBySide ? [new THREE.Scene(), new THREE.Scene()] : [new THREE.Scene()];
  for (const s of scenes) {
    s.background = new THREE.Color(0x20242a);
    s.add(new THREE.AmbientLight(0xffffff, 0.55));
    const sun = new THREE.DirectionalLight(0xffffff, 0.9);
    sun.position.set(0.3, -1, -0.6);
    s.add(sun);
  }

  const objects = [];
  let bbMin = [Infinity, Infinity, Infinity], bbMax = [-Infinity, -Infinity, -Infinity];
  for (const layer of layers) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(layer.positions, 3));
    g.setAttribute('color', new THREE.BufferAttribute(colorsFor(layer, status.mode, null), 3));
    let obj;
    if (layer.faces && layer.faces.length) {
      g.setIndex(new THREE.BufferAttribute(layer.faces, 1));
      g.computeVertexNormals();
      obj = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide }));
    } else {
      obj = new THREE.Points(g, new THREE.PointsMaterial({ vertexColors: true, size: 0.025, sizeAttenuation: true }));
    }
    obj.userData.layer = layer;
    const target = sideBySide ? (isPred(layer) ? scenes[1] : scenes[0]) : scenes[0];
    target.add(obj);
    objects.push(obj);
    for (let i = 0; i < layer.count; ++i)
      for (let a = 0; a < 3; ++a) {
        const v = layer.positions[3 * i + a];
        if (v < bbMin[a]) bbMin[a] = v;
        if (v > bbMax[a]) bbMax[a] = v;
      }
  }
  if (!layers.length) { bbMin = [-1, -1, 0.5]; bbMax = [1, 1, 4]; }

  // Camera frustum of the input view (camera space: the origin is the camera).
  if (data.camera) {
    const k = data.camera, d = Math.max(0.5, Math.min(bbMax[2], 6) * 0.25);
    const corners = [[0, 0], [k.width, 0], [k.width, k.height], [0, k.height]].map(([u, v]) => new THREE.Vector3((u - k.cx) * d / k.fx, (v - k.cy) * d / k.fy, d));
    const pts = [];
    for (let i = 0; i < 4; ++i) { pts.push(new THREE.Vector3(0, 0, 0), corners[i], corners[i], corners[(i + 1) % 4]); }
    for (const s of scenes) s.add(new THREE.LineSegments(new THREE.BufferGeometry().setFromPoints(pts), new THREE.LineBasicMaterial({ color: 0xffcc33 })));
  }
  if (data.image) {
    const pip = document.getElementById('pip');
    pip.src = data.image;
    pip.hidden = false;
  }

  // Orbit / pan / zoom around a target; y is down in the data, so the camera's up is -y.
  const centre = new THREE.Vector3((bbMin[0] + bbMax[0]) / 2, (bbMin[1] + bbMax[1]) / 2, (bbMin[2] + bbMax[2]) / 2);
  const camera = new THREE.PerspectiveCamera(55, 1, 0.01, 200);
  camera.up.set(0, -1, 0);
  const orbit = { target: centre.clone(), radius: Math.max(1, centre.length()), theta: Math.PI, phi: Math.PI / 2 - 0.25 };
  function placeCamera() {
    const r = orbit.radius, sp = Math.sin(orbit.phi);
    // theta = pi looks from the camera origin side (z < target) towards +z.
    camera.position.set(orbit.target.x + r * sp * Math.sin(orbit.theta), orbit.target.y - r * Math.cos(orbit.phi), orbit.target.z + r * sp * Math.cos(orbit.theta));
    camera.lookAt(orbit.target);
  }
  let drag = null;
  renderer.domElement.addEventListener('pointerdown', (e) => { drag = { x: e.clientX, y: e.clientY, pan: e.button !== 0 || e.shiftKey }; renderer.domElement.setPointerCapture(e.pointerId); });
  renderer.domElement.addEventListener('pointerup', () => { drag = null; });
  renderer.domElement.addEventListener('contextmenu', (e) => e.preventDefault());
  renderer.domElement.addEventListener('pointermove', (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.pan) {
      const right = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 0);
      const up = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 1);
      const s = orbit.radius * 0.0015;
      orbit.target.addScaledVector(right, -dx * s).addScaledVector(up, dy * s);
    } else {
      orbit.theta -= dx * 0.005;
      orbit.phi = Math.min(Math.PI - 0.05, Math.max(0.05, orbit.phi - dy * 0.005));
    }
    draw();
  });
  renderer.domElement.addEventListener('wheel', (e) => { e.preventDefault(); orbit.radius *= Math.exp(e.deltaY * 0.001); draw(); }, { passive: false });

  function draw() {
    const w = container.clientWidth, h = container.clientHeight;
    renderer.setSize(w, h, false);
    placeCamera();
    renderer.setScissorTest(true);
    const parts = scenes.length;
    for (let i = 0; i < parts; ++i) {
      const x = Math.floor(i * w / parts), pw = Math.floor(w / parts);
      renderer.setViewport(x, 0, pw, h);
      renderer.setScissor(x, 0, pw, h);
      camera.aspect = pw / h;
      camera.updateProjectionMatrix();
      renderer.render(scenes[i], camera);
    }
  }
  window.addEventListener('resize', draw);

  let highlight = null;
  function recolor() {
    for (const o of objects) {
      o.geometry.attributes.color.array.set(colorsFor(o.userData.layer, status.mode, highlight));
      o.geometry.attributes.color.needsUpdate = true;
    }
    for (const b of document.querySelectorAll('#modes button')) b.classList.toggle('active', b.dataset.mode === status.mode);
    for (const r of document.querySelectorAll('#instances .instance-row'))
      r.classList.toggle('active', highlight !== null && Number(r.dataset.id) === highlight.id && r.dataset.layer === highlight.layer);
    draw();
  }
  status.setMode = (mode) => { status.mode = mode; recolor(); };
  status.highlight = (layer, id) => { highlight = (id === null) ? null : { layer, id }; recolor(); };
  for (const b of document.querySelectorAll('#modes button')) b.addEventListener('click', () => status.setMode(b.dataset.mode));

  buildLegend(layers);
  const list = document.getElementById('instances');
  const shown = layers.filter((l) => l.instance).slice(0, sideBySide ? 2 : 1);
  for (const layer of shown)
    for (const inst of instanceTable(layer)) {
      const row = document.createElement('div');
      row.className = 'instance-row';
      row.dataset.id = inst.id;
      row.dataset.layer = inst.layer;
      const sw = document.createElement('span');
      sw.className = 'swatch';
      sw.style.background = `rgb(${instanceColor(inst.id).join(',')})`;
      const name = data.class_names[inst.semantic] || 'unknown';
      row.append(sw, document.createTextNode(`${inst.layer}: #${inst.id} ${name} (${inst.vertices} vertices)`));
      row.addEventListener('click', () => status.highlight(inst.layer, highlight && highlight.id === inst.id && highlight.layer === inst.layer ? null : inst.id));
      list.appendChild(row);
    }
  document.getElementById('title').textContent = data.title + (sideBySide ? ' — ground truth | prediction' : '');

  const initial = new URLSearchParams(location.hash.slice(1)).get('mode');
  if (initial) status.mode = initial;
  recolor();
  status.ready = true;
}

main().catch((e) => { reportError('viewer error: ' + e.message); status.ready = true; });
