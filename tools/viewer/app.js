// tiltmap's live viewer: the MLS map, its planes, the nav grid, the robot and the PTU, the sweep's
// progress and the services' heartbeats, fed by `tiltmap view` over a WebSocket (README.md here
// has the protocol).  World frame: x forward, y left, z up, metres (docs/design.md §2).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const params = new URLSearchParams(location.search);
const H0 = parseFloat(params.get('h0') || '1.0');          // tilt axis height (m): not on the bus
const STALE_S = 3.0;                                         // heartbeat age that greys a service
const THIN = 0.01;                                           // slab thickness of a horizontal patch (m)
// The colours are not here: the server sends the project's one palette (tools/tiltmap/png.py,
// the same as map.png, planes.png and nav_grid.png) as the first frame, a `palette` message.
const hex = ([r, g, b]) => (r << 16) | (g << 8) | b;
let KIND_COLOURS = null, PLANE_PALETTE = [], NO_PLANE = 0, GRID_RGBA = [], GRID_NAMES = [];
function setPalette(m) {
  KIND_COLOURS = { vertical: hex(m.kind.vertical), horizontal: hex(m.kind.horizontal) };
  PLANE_PALETTE = m.planes.map(hex);
  NO_PLANE = hex(m.no_plane);
  // nav grid classes: unknown (transparent over the scene), free, obstacle, negative obstacle
  GRID_RGBA = m.nav_classes.map((c, k) => [...c, k === 0 ? 0 : 255]);
  GRID_NAMES = m.nav_class_names;
}

// ------------------------------------------------------------------ three.js scene
const container = document.getElementById('view');
let renderer;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
} catch (e) {
  document.getElementById('mapinfo').textContent = `WebGL is not available in this browser (${e.message})`;
  throw e;
}
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.setClearColor(0xeef0f3);
container.appendChild(renderer.domElement);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(45, window.innerWidth / window.innerHeight, 0.05, 200);
camera.up.set(0, 0, 1);
camera.position.set(-4, -6, 7);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(3, 3, 0);
controls.update();
scene.add(new THREE.AmbientLight(0xffffff, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.4);
sun.position.set(-3, -5, 10);
scene.add(sun);
const axes = new THREE.AxesHelper(0.5);
scene.add(axes);

window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});

// ------------------------------------------------------------------ state
const state = {
  snapshot: null,          // {header, arrays}
  planes: null,            // {header, arrays}
  planeOfBlock: null,      // Int32Array per block, -1 none
  grid: null,
  colourBy: 'kind',
  heartbeats: new Map(),   // name -> message
  now: 0,                  // bus time (us) from the server's status
  fitted: false,
  rendered: 0,
};
window.tiltmapViewer = state;   // for tests and the console

// ------------------------------------------------------------------ binary frames
function unpack(buffer) {
  const n = new DataView(buffer).getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, n)));
  const types = { f32: Float32Array, i32: Int32Array, u8: Uint8Array, i8: Int8Array, f64: Float64Array };
  const arrays = {};
  for (const a of header.arrays) arrays[a.name] = new types[a.dtype](buffer, a.offset, a.length);
  return { header, arrays };
}

// ------------------------------------------------------------------ blocks
const boxGeometry = new THREE.BoxGeometry(1, 1, 1);
const blockMaterial = new THREE.MeshLambertMaterial({ color: 0xffffff });
let blocks = null;         // InstancedMesh, reallocated when it must grow

function ensureCapacity(n) {
  if (blocks && blocks.instanceMatrix.count >= n) return;
  let cap = 1024;
  while (cap < n) cap *= 2;
  if (blocks) { scene.remove(blocks); blocks.dispose(); }
  blocks = new THREE.InstancedMesh(boxGeometry, blockMaterial, cap);
  blocks.instanceMatrix.setUsage(THREE.DynamicDrawUsage);
  blocks.setColorAt(0, new THREE.Color());
  blocks.count = 0;
  scene.add(blocks);
}

function clipZ() {
  const v = parseFloat(document.getElementById('clipZ').value);
  return Number.isFinite(v) ? v : Infinity;
}

function layoutBlocks() {
  const s = state.snapshot;
  if (!s) return;
  const { header: h, arrays: a } = s;
  const n = h.nblocks, cs = h.cell_size, [ox, oy] = h.origin;
  ensureCapacity(n);
  const m = new THREE.Matrix4(), q = new THREE.Quaternion(), p = new THREE.Vector3(), sc = new THREE.Vector3();
  const cut = clipZ();
  let shown = 0;
  for (let k = 0; k < n; k++) {
    const vertical = a.kind[k] === 1;
    const hz = Math.max(vertical ? a.height[k] : 0, THIN);
    const top = vertical ? a.z[k] : a.z[k] + THIN / 2;
    // a block hidden by the cut is scaled to nothing (keeps instance id = block index for picking)
    const hidden = top - hz > cut;
    p.set(ox + (a.cell_i[k] + 0.5) * cs, oy + (a.cell_j[k] + 0.5) * cs, top - hz / 2);
    sc.set(hidden ? 0 : cs, hidden ? 0 : cs, hidden ? 0 : hz);
    m.compose(p, q, sc);
    blocks.setMatrixAt(k, m);
    if (!hidden) shown++;
  }
  blocks.count = n;
  blocks.instanceMatrix.needsUpdate = true;
  blocks.computeBoundingSphere();
  colourBlocks();
  return shown;
}

function planeColour(id) {
  const ids = state.planes ? state.planes.header.planes.map(p => p.id) : [];
  const k = ids.indexOf(id);
  return k < 0 ? NO_PLANE : PLANE_PALETTE[k % PLANE_PALETTE.length];
}

function colourBlocks() {
  const s = state.snapshot;
  if (!s || !blocks || !KIND_COLOURS) return;
  const c = new THREE.Color();
  const byPlane = state.colourBy === 'plane';
  const pob = state.planeOfBlock;
  for (let k = 0; k < s.header.nblocks; k++) {
    if (byPlane) c.setHex(pob && pob[k] >= 0 ? planeColour(pob[k]) : NO_PLANE);
    else c.setHex(s.arrays.kind[k] === 1 ? KIND_COLOURS.vertical : KIND_COLOURS.horizontal);
    blocks.setColorAt(k, c);
  }
  blocks.instanceColor.needsUpdate = true;
  updateLegend();
}

function planeOfBlock() {
  const s = state.snapshot, pl = state.planes;
  if (!s || !pl) return null;
  const n = s.header.nblocks;
  const out = new Int32Array(n).fill(-1);
  if (pl.header.nblocks === n) {             // the planes of this very block list: its inliers
    let at = 0;
    for (const p of pl.header.planes) {
      for (let k = 0; k < p.ninliers; k++) {
        const b = pl.arrays.inlier_block[at + k];
        if (b >= 0 && b < n) out[b] = p.id;
      }
      at += p.ninliers;
    }
    state.planeMatch = 'inliers';
    return out;
  }
  // Planes of an older map (the newest planes are on their way): a block takes the nearest
  // plane within 2 cells of it and inside its extent, so the colours do not flicker meanwhile.
  const a = s.arrays, cs = s.header.cell_size, tol = 2 * cs;
  const best = new Float32Array(n).fill(tol);
  for (const p of pl.header.planes) {
    const [px, py, pz] = p.point, [nx, ny, nz] = p.normal, [ux, uy, uz] = p.axis_u, [vx, vy, vz] = p.axis_v;
    const [u0, u1, v0, v1] = p.extent;
    for (let k = 0; k < n; k++) {
      const dx = a.x[k] - px, dy = a.y[k] - py, dz = (a.kind[k] === 1 ? a.z[k] - a.height[k] / 2 : a.z[k]) - pz;
      const d = Math.abs(dx * nx + dy * ny + dz * nz);
      if (d >= best[k]) continue;
      const u = dx * ux + dy * uy + dz * uz, v = dx * vx + dy * vy + dz * vz;
      if (u < u0 - tol || u > u1 + tol || v < v0 - tol || v > v1 + tol) continue;
      best[k] = d;
      out[k] = p.id;
    }
  }
  state.planeMatch = 'distance';
  return out;
}

function fitCamera() {
  const s = state.snapshot;
  if (state.fitted || !s || s.header.nblocks === 0) return;
  const box = new THREE.Box3();
  const v = new THREE.Vector3();
  for (let k = 0; k < s.header.nblocks; k++) box.expandByPoint(v.set(s.arrays.x[k], s.arrays.y[k], s.arrays.z[k]));
  const c = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3());
  const r = Math.max(size.x, size.y, 2);
  controls.target.set(c.x, c.y, 0);
  camera.position.set(c.x - 0.55 * r, c.y - 0.8 * r, 0.95 * r + 1);
  controls.update();
  state.fitted = true;
}

// ------------------------------------------------------------------ planes
const planeGroup = new THREE.Group();
scene.add(planeGroup);

function drawPlanes() {
  for (const child of [...planeGroup.children]) { planeGroup.remove(child); child.geometry.dispose(); child.material.dispose(); }
  if (!state.planes) return;
  for (const p of state.planes.header.planes) {
    const [u0, u1, v0, v1] = p.extent;
    const P = new THREE.Vector3(...p.point), U = new THREE.Vector3(...p.axis_u), V = new THREE.Vector3(...p.axis_v);
    const corner = (u, v) => P.clone().addScaledVector(U, u).addScaledVector(V, v);
    const pts = [corner(u0, v0), corner(u1, v0), corner(u1, v1), corner(u0, v1)];
    const g = new THREE.BufferGeometry().setFromPoints(pts);
    g.setIndex([0, 1, 2, 0, 2, 3]);
    const mat = new THREE.MeshBasicMaterial({ color: planeColour(p.id), transparent: true, opacity: 0.12,
                                              side: THREE.DoubleSide, depthWrite: false });
    const mesh = new THREE.Mesh(g, mat);
    mesh.renderOrder = 2;
    planeGroup.add(mesh);
    const edge = new THREE.LineLoop(new THREE.BufferGeometry().setFromPoints(pts),
                                    new THREE.LineBasicMaterial({ color: planeColour(p.id) }));
    planeGroup.add(edge);
  }
}

// ------------------------------------------------------------------ nav grid overlay
let gridMesh = null;
function drawGrid() {
  const g = state.grid;
  if (!g || !GRID_RGBA.length) return;
  const { width: w, height: h, resolution: res, x_min, y_min } = g.header;
  const rgba = new Uint8Array(w * h * 4);
  const cls = g.arrays.classes;
  for (let k = 0; k < w * h; k++) {
    const c = GRID_RGBA[cls[k]] || GRID_RGBA[0];
    rgba.set(c, 4 * k);
  }
  const tex = new THREE.DataTexture(rgba, w, h, THREE.RGBAFormat);   // row 0 = y_min (v = 0)
  tex.colorSpace = THREE.SRGBColorSpace;
  tex.magFilter = THREE.NearestFilter;
  tex.minFilter = THREE.NearestFilter;
  tex.needsUpdate = true;
  if (gridMesh) { scene.remove(gridMesh); gridMesh.geometry.dispose(); gridMesh.material.map.dispose(); gridMesh.material.dispose(); }
  gridMesh = new THREE.Mesh(new THREE.PlaneGeometry(w * res, h * res),
                            new THREE.MeshBasicMaterial({ map: tex, transparent: true, opacity: 0.85, depthWrite: false,
                                                          polygonOffset: true, polygonOffsetFactor: -4 }));
  // just above the floor patches' slabs so that the floor reads as the grid
  gridMesh.position.set(x_min + w * res / 2, y_min + h * res / 2, THIN + 0.005);
  gridMesh.renderOrder = 1;
  gridMesh.visible = document.getElementById('showGrid').checked;
  scene.add(gridMesh);
}

// ------------------------------------------------------------------ robot, PTU, last scan
const robot = new THREE.Group();
const robotArrow = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(0, 0, 0.02), 0.6, 0x111111, 0.2, 0.12);
robot.add(robotArrow);
const mast = new THREE.Mesh(new THREE.CylinderGeometry(0.03, 0.03, H0, 12), new THREE.MeshLambertMaterial({ color: 0x555555 }));
mast.rotation.x = Math.PI / 2;
mast.position.z = H0 / 2;
robot.add(mast);
const head = new THREE.Group();           // at the tilt axis, turned by pan; the beam turned by tilt
head.position.z = H0;
robot.add(head);
const beam = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(0, 0, 0), 1.0, 0xe0218a, 0.15, 0.08);
head.add(beam);
robot.visible = false;        // until a ROBOT_POSE arrives: no guessing where it is
scene.add(robot);
let pose = { x: 0, y: 0, theta: 0 }, ptu = { pan: 0, tilt: 0 };
function placeRobot() {
  robot.position.set(pose.x, pose.y, 0);
  robot.rotation.z = pose.theta;
  head.rotation.z = ptu.pan;
  // negative tilt looks down (docs/design.md §4): the beam's direction in the head frame
  beam.setDirection(new THREE.Vector3(Math.cos(ptu.tilt), 0, Math.sin(ptu.tilt)));
}
placeRobot();

const scanPoints = new THREE.Points(new THREE.BufferGeometry(), new THREE.PointsMaterial({ color: 0xffb000, size: 3, sizeAttenuation: false }));
scene.add(scanPoints);

// ------------------------------------------------------------------ panel
const $ = id => document.getElementById(id);
function updateMapInfo() {
  const s = state.snapshot;
  if (!s) return;
  const h = s.header;
  const nv = s.arrays.kind.reduce((acc, k) => acc + (k === 1 ? 1 : 0), 0);
  let text = `snapshot ${h.seq}: ${h.nblocks} blocks (${nv} vertical, ${h.nblocks - nv} horizontal), ` +
             `${h.points_inserted} points, cell ${(h.cell_size * 1000).toFixed(0)} mm`;
  if (state.planes) text += `; ${state.planes.header.planes.length} planes of snapshot ${state.planes.header.snapshot_seq}` +
                            (state.planeMatch === 'distance' ? ' (blocks matched by distance)' : '');
  if (state.grid) text += `; grid ${state.grid.header.width}×${state.grid.header.height} for a ${state.grid.header.robot_size.toFixed(2)} m robot`;
  $('mapinfo').textContent = text;
}

function updateLegend() {
  const sw = c => `<span class="sw" style="background:#${c.toString(16).padStart(6, '0')}"></span>`;
  let html = '';
  if (!KIND_COLOURS) return;
  if (state.colourBy === 'kind') html += `${sw(KIND_COLOURS.vertical)}vertical${sw(KIND_COLOURS.horizontal)}horizontal`;
  else if (state.planes) {
    for (const p of state.planes.header.planes) html += `${sw(planeColour(p.id))}${p.id} ${p.label_name}`;
    html += `${sw(NO_PLANE)}none`;
  }
  if (state.grid) {
    html += '<br>grid:';
    for (let k = 1; k < 4; k++) {
      const [r, g, b] = GRID_RGBA[k];
      html += `${sw((r << 16) | (g << 8) | b)}${GRID_NAMES[k]} ${state.grid.header.counts[k]}`;
    }
  }
  $('legend').innerHTML = html;
}

function updateServices() {
  const body = document.querySelector('#services tbody');
  const rows = [...state.heartbeats.values()].sort((a, b) => a.name.localeCompare(b.name));
  body.innerHTML = '';
  for (const hb of rows) {
    const age = state.now ? Math.max(0, (state.now - hb.t) / 1e6) : 0;
    const tr = document.createElement('tr');
    if (age > STALE_S) tr.className = 'stale';
    tr.title = Object.entries(hb.counters).map(([k, v]) => `${k}=${v}`).join(' ') + (hb.detail ? `\n${hb.detail}` : '');
    tr.innerHTML = `<td>${hb.name}</td><td class="${hb.state}">${hb.state}</td><td>${age.toFixed(1)} s</td>`;
    body.appendChild(tr);
  }
}

function updateSweep(m) {
  $('sweepstate').textContent = `sweep ${m.sweep_id}: ${m.state_name}` + (m.npans > 1 ? ` (pan ${m.pan_index + 1}/${m.npans})` : '');
  $('progressbar').style.width = `${(100 * Math.min(1, Math.max(0, m.progress))).toFixed(1)}%`;
  $('progresstext').textContent = `${(100 * m.progress).toFixed(0)}% · ${m.scans} scans` + (m.message ? ` · ${m.message}` : '');
}

// ------------------------------------------------------------------ picking
const raycaster = new THREE.Raycaster();
let downAt = null;
renderer.domElement.addEventListener('pointerdown', e => { downAt = [e.clientX, e.clientY]; });
renderer.domElement.addEventListener('pointerup', e => {
  if (!downAt || Math.hypot(e.clientX - downAt[0], e.clientY - downAt[1]) > 4) return;   // a drag, not a click
  pick(e.clientX, e.clientY);
});
function pick(px, py) {
  if (!blocks || !state.snapshot) return null;
  const ndc = new THREE.Vector2((px / window.innerWidth) * 2 - 1, -(py / window.innerHeight) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  const hit = raycaster.intersectObject(blocks, false)[0];
  if (!hit || hit.instanceId === undefined) { $('pick').textContent = 'no block there'; return null; }
  const k = hit.instanceId, a = state.snapshot.arrays;
  const info = {
    block: k, cell: [a.cell_i[k], a.cell_j[k]], x: a.x[k], y: a.y[k], z: a.z[k], height: a.height[k],
    variance: a.variance[k], hits: a.hits[k], kind: a.kind[k] === 1 ? 'vertical' : 'horizontal',
    traversable: (a.flags[k] & 1) === 1, plane: state.planeOfBlock ? state.planeOfBlock[k] : -1,
  };
  $('pick').textContent =
    `block ${k}  cell (${info.cell[0]}, ${info.cell[1]})  ${info.kind}\n` +
    `x ${info.x.toFixed(3)}  y ${info.y.toFixed(3)}  z ${info.z.toFixed(3)} m\n` +
    `height ${info.height.toFixed(3)} m  σ ${(Math.sqrt(info.variance) * 1000).toFixed(1)} mm  hits ${info.hits}\n` +
    `plane ${info.plane}${info.traversable ? '  traversable' : ''}`;
  state.picked = info;
  return info;
}
window.tiltmapPick = pick;

// ------------------------------------------------------------------ controls of the panel
for (const r of document.querySelectorAll('input[name=colour]')) {
  r.addEventListener('change', () => { state.colourBy = r.value; colourBlocks(); });
}
$('showPlanes').addEventListener('change', e => { planeGroup.visible = e.target.checked; });
$('showGrid').addEventListener('change', e => { if (gridMesh) gridMesh.visible = e.target.checked; });
$('showPoints').addEventListener('change', e => { scanPoints.visible = e.target.checked; });
$('clipZ').addEventListener('change', () => layoutBlocks());
if (params.get('colour') === 'plane') {
  document.querySelector('input[name=colour][value=plane]').checked = true;
  state.colourBy = 'plane';
}

// ------------------------------------------------------------------ messages
let socket = null;
let needsTitle = false;
function onFrame(data) {
  if (typeof data === 'string') {
    const m = JSON.parse(data);
    switch (m.type) {
      case 'palette':
        setPalette(m);
        colourBlocks(); drawGrid(); drawPlanes(); updateLegend(); requestRender();
        break;
      case 'status':
        state.now = m.now;
        $('source').textContent = m.source === 'log' ? `replay of ${m.log} ×${m.speed}${m.replay_done ? ' (done)' : ''}` : 'live bus';
        updateServices();
        break;
      case 'heartbeat': state.heartbeats.set(m.name, m); updateServices(); break;
      case 'sweep': updateSweep(m); break;
      case 'pose': pose = state.pose = m; robot.visible = true; placeRobot(); requestRender(); break;
      case 'ptu': ptu = state.ptu = m; placeRobot(); requestRender(); break;
    }
    return;
  }
  const f = unpack(data);
  requestRender();
  switch (f.header.type) {
    case 'snapshot':
      state.snapshot = f;
      state.planeOfBlock = planeOfBlock();
      layoutBlocks();
      fitCamera();
      updateMapInfo();
      needsTitle = true;
      break;
    case 'planes':
      state.planes = f;
      state.planeOfBlock = planeOfBlock();
      drawPlanes();
      colourBlocks();
      updateMapInfo();
      break;
    case 'grid':
      state.grid = f;
      drawGrid();
      updateMapInfo();
      updateLegend();
      needsTitle = true;
      break;
    case 'points': {
      const g = new THREE.BufferGeometry();
      g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(f.arrays.xyz), 3));
      scanPoints.geometry.dispose();
      scanPoints.geometry = g;
      break;
    }
  }
}

function connect() {
  socket = new WebSocket(`ws://${location.host}/ws`);
  socket.binaryType = 'arraybuffer';
  socket.onmessage = e => onFrame(e.data);
  socket.onclose = () => { $('source').textContent = 'disconnected, retrying…'; setTimeout(connect, 1000); };
}
connect();

// ------------------------------------------------------------------ rendering, on demand
// Drawn only when something changed (a message, the camera, a toggle): a software-rendered page
// (headless, no GPU) stays responsive, and an idle viewer costs nothing.
let framePending = false;
function requestRender() {
  if (!framePending) { framePending = true; requestAnimationFrame(frame); }
}
function frame() {
  framePending = false;
  renderer.render(scene, camera);
  if (needsTitle && state.snapshot) {
    // after this frame has drawn the newest map: tests wait for this title
    needsTitle = false;
    state.rendered = state.snapshot.header.nblocks;
    document.title = `rendered ${state.rendered} blocks` + (state.grid ? ' and grid' : '');
    if (socket && socket.readyState === 1) socket.send(JSON.stringify({ type: 'rendered', blocks: state.rendered, grid: !!state.grid }));
  }
}
controls.addEventListener('change', requestRender);
window.addEventListener('resize', requestRender);
for (const el of document.querySelectorAll('#panel input')) el.addEventListener('change', requestRender);
requestRender();
