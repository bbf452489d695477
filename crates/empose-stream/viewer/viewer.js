// empose's live viewer: the body model's skinned mesh (/body.glb, from the
// server's glTF export) driven by the poses of `empose stream` over its
// WebSocket (docs/stream.md), with the sensors as measured, a ground, an orbit
// camera, poses/s and latency, and a pause button. `window.empose` holds what
// the page has seen, for tests.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const state = (window.empose = {
  connected: false, hello: null, bodyLoaded: false, poses: 0, applied: 0, dropped: 0,
  lastSeq: null, paused: false, errors: [],
});
// For scripted looks (tests, screenshots from other angles); not serialisable.
Object.defineProperty(state, 'view', { enumerable: false, value: {} });

const hud = document.getElementById('hud');
const renderer = new THREE.WebGLRenderer({ antialias: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.shadowMap.enabled = true; // the feet's shadows show whether they meet the ground
renderer.setSize(window.innerWidth, window.innerHeight);
document.body.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x20242c);
const camera = new THREE.PerspectiveCamera(40, window.innerWidth / window.innerHeight, 0.05, 200);
camera.position.set(1.8, 1.5, 3.6);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0, 0.9, 0);
controls.enableDamping = true;
Object.assign(state.view, { camera, controls });

scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 2.2);
const sunOffset = new THREE.Vector3(2, 6, 3);
sun.position.copy(sunOffset);
sun.castShadow = true;
sun.shadow.mapSize.set(1024, 1024);
Object.assign(sun.shadow.camera, { left: -1.5, right: 1.5, top: 1.5, bottom: -1.5, near: 0.5, far: 15 });
scene.add(sun);
scene.add(sun.target);

// The ground: found from the lowest joint and how far the rest mesh's soles lie below it.
const ground = new THREE.Group();
const floor = new THREE.Mesh(new THREE.CircleGeometry(8, 64), new THREE.MeshStandardMaterial({ color: 0x3a404c, roughness: 1 }));
floor.rotation.x = -Math.PI / 2;
floor.receiveShadow = true;
ground.add(floor);
const grid = new THREE.GridHelper(16, 32, 0x7a8290, 0x555c68);
grid.position.y = 0.002;
ground.add(grid);
scene.add(ground);
let soleBelowLowestJoint = 0;
// The ground: the median over the last two seconds of each pose's lowest point (the stance foot's).
const lowestPoints = [];

window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});

// The skinned body and its bones in the hello's joint order.
let bones = null;
let restRoot = null;
let modelFrame = scene; // the glb's node that turns a +Z-up model to +Y up, when it has one
const upIndex = () => (state.hello && state.hello.up_axis === 'z' ? 2 : 1);

// The mesh is fetched in the estimated shape (a running mean of each pose's,
// which jitters), again when that mean moves away from the drawn one, at most
// every two seconds.
let body = null;
let bodyBetas = null;
let bodyLoading = false;
let bodyAsked = -Infinity;
function loadBody(betas) {
  bodyLoading = true;
  bodyAsked = performance.now();
  const query = betas ? '?betas=' + betas.map((b) => b.toFixed(3)).join(',') : '';
  new GLTFLoader().load('/body.glb' + query, (gltf) => {
    if (body) body.removeFromParent();
    body = gltf.scene;
    modelFrame = scene;
    scene.add(body);
    const byName = {};
    body.traverse((o) => {
      if (o.isBone) byName[o.name] = o;
      if (o.isSkinnedMesh) {
        o.frustumCulled = false; // its bounds are the rest pose's
        o.castShadow = true;
      }
      if (o.name === 'z-up to y-up') modelFrame = o;
    });
    body.updateMatrixWorld(true);
    let lowestVertex = Infinity;
    body.traverse((o) => {
      if (o.isSkinnedMesh) {
        o.geometry.computeBoundingBox();
        lowestVertex = Math.min(lowestVertex, o.geometry.boundingBox.min.getComponent(upIndexOfRest()));
      }
    });
    const lowestJoint = Math.min(...Object.values(byName).map((b) => b.getWorldPosition(new THREE.Vector3()).y));
    soleBelowLowestJoint = lowestVertex - lowestJoint;
    // The shape as the server read it from the query (three decimals).
    bodyBetas = betas ? betas.map((b) => Number(b.toFixed(3))) : null;
    state.bodyLoaded = true;
    state.bodyLoads = (state.bodyLoads || 0) + 1;
    state.byName = byName;
    bodyLoading = false;
    bindBones();
    // The new bones start at rest: put the pose on screen back on them.
    if (drawnPose) pose(drawnPose);
  }, undefined, (e) => { bodyLoading = false; state.errors.push('body.glb: ' + e); });
}
loadBody(null);

let meanBetas = null;
function shapeMoved(betas) {
  meanBetas = meanBetas ? meanBetas.map((m, i) => m + 0.02 * ((betas[i] || 0) - m)) : betas.slice();
  if (!bodyBetas) return true;
  return meanBetas.some((b, i) => Math.abs(b - (bodyBetas[i] || 0)) > 0.1);
}

// The rest mesh's height axis in its own frame (before the glb's wrapper node).
function upIndexOfRest() { return modelFrame === scene ? 1 : 2; }

function bindBones() {
  if (!state.bodyLoaded || !state.hello) return;
  bones = state.hello.joint_names.map((n) => state.byName[n] || null);
  const missing = state.hello.joint_names.filter((n, j) => !bones[j]);
  if (missing.length) state.errors.push('joints without a bone: ' + missing.join(', '));
  const root = state.hello.parents.indexOf(-1);
  restRoot = bones[root] ? bones[root].position.clone() : new THREE.Vector3();
  state.root = root;
  makeSensors();
}

// Sensors: a small box each (long side along the sensor's x) with its axes.
let sensors = [];
function makeSensors() {
  sensors.forEach((s) => s.removeFromParent());
  sensors = state.hello.sensors.map(() => {
    const s = new THREE.Mesh(new THREE.BoxGeometry(0.045, 0.03, 0.012), new THREE.MeshStandardMaterial({ color: 0xff8c1a, roughness: 0.5 }));
    s.add(new THREE.AxesHelper(0.07));
    s.visible = false;
    modelFrame.add(s);
    return s;
  });
}

const toScene = (p) => {
  const v = new THREE.Vector3(p[0], p[1], p[2]);
  return modelFrame === scene ? v : v.applyMatrix4(modelFrame.matrixWorld);
};

let lastPose = null;
let drawnPose = null;

// What is on screen, for tests: the pose drawn, the shape drawn, and the skinned
// positions (scene coordinates) of vertices `ids`, as three.js's skinning puts them.
state.view.drawn = (ids) => {
  if (!body || !drawnPose) return null;
  let mesh = null;
  body.traverse((o) => { if (o.isSkinnedMesh) mesh = o; });
  body.updateMatrixWorld(true);
  mesh.skeleton.update();
  const vertices = ids.map((i) => {
    const v = mesh.getVertexPosition(i, new THREE.Vector3()).applyMatrix4(mesh.matrixWorld);
    return [v.x, v.y, v.z];
  });
  return { rotations: drawnPose.rotations, root_translation: drawnPose.root_translation, betas: bodyBetas, vertices };
};

function apply(m) {
  if (!bones) return;
  pose(m);
  state.applied += 1;
}

function pose(pose) {
  drawnPose = pose;
  pose.rotations.forEach((q, j) => { if (bones[j]) bones[j].quaternion.set(q[1], q[2], q[3], q[0]); });
  const t = pose.root_translation;
  const root = bones[state.root];
  if (root) root.position.set(restRoot.x + t[0], restRoot.y + t[1], restRoot.z + t[2]);
  const show = document.getElementById('show-sensors').checked;
  (pose.sensor_positions || []).forEach((p, s) => {
    const m = sensors[s];
    if (!m) return;
    const q = pose.sensor_rotations[s];
    m.visible = show && p !== null && q !== null;
    if (m.visible) {
      m.position.set(p[0], p[1], p[2]);
      m.quaternion.set(q[1], q[2], q[3], q[0]);
    }
  });
  const up = upIndex();
  lowestPoints.push(Math.min(...pose.joints.map((j) => j[up])) + soleBelowLowestJoint);
  if (lowestPoints.length > 120) lowestPoints.shift();
  const sorted = lowestPoints.slice().sort((a, b) => a - b);
  ground.position.y = sorted[Math.floor(sorted.length / 2)]; // a +Z-up model's z is the scene's y
  state.groundHeight = ground.position.y;
  const pelvis = toScene(pose.joints[state.root]);
  sun.target.position.copy(pelvis);
  sun.position.copy(pelvis).add(sunOffset);
  if (document.getElementById('follow').checked) {
    const delta = new THREE.Vector3(pelvis.x - controls.target.x, 0, pelvis.z - controls.target.z);
    controls.target.add(delta);
    camera.position.add(delta);
    if (state.applied === 0) {
      controls.target.y = pelvis.y;
      camera.position.y = pelvis.y + 0.6;
    }
  }
  // How far the drawn skeleton is from the server's joints (metres; the drawn
  // shape is a mean, the server's each pose's) and how far each bone's direction
  // (degrees, bones over 5 cm): a check that the page poses the mesh right.
  if (body) body.updateMatrixWorld(true);
  const drawn = bones.map((b) => (b ? b.getWorldPosition(new THREE.Vector3()) : null));
  const sent = pose.joints.map(toScene);
  let worst = 0;
  let worstAngle = 0;
  drawn.forEach((d, j) => {
    if (!d) return;
    worst = Math.max(worst, d.distanceTo(sent[j]));
    const p = state.hello.parents[j];
    if (p < 0 || !drawn[p]) return;
    const a = d.clone().sub(drawn[p]);
    const b = sent[j].clone().sub(sent[p]);
    if (b.length() > 0.05) worstAngle = Math.max(worstAngle, THREE.MathUtils.radToDeg(a.angleTo(b)));
  });
  state.skeletonError = worst;
  state.boneAngleError = worstAngle;
}

// Figures over the last second.
let windowStart = performance.now();
let windowPoses = 0;
let latencies = [];
let rate = 0;
let latencyMs = null;
function updateHud() {
  const now = performance.now();
  if (now - windowStart >= 1000) {
    rate = (windowPoses * 1000) / (now - windowStart);
    latencies.sort((a, b) => a - b);
    latencyMs = latencies.length ? latencies[Math.floor(latencies.length / 2)] / 1000 : null;
    windowStart = now;
    windowPoses = 0;
    latencies = [];
  }
  const p = lastPose;
  const lines = [
    state.connected ? 'connected' : 'disconnected (retrying)',
    `poses/s     ${rate.toFixed(1)}`,
    `latency     ${latencyMs === null ? '-' : latencyMs.toFixed(2) + ' ms'} (server: packet in to pose, median)`,
    `dropped     ${state.dropped} (this viewer too slow)`,
    `sensors     ${p ? p.sensors_present + ' / ' + p.sensor_positions.length : '-'}${p && !p.complete ? ' (incomplete frame)' : ''}`,
    `frame       ${p ? p.seq : '-'}${state.paused ? '   PAUSED' : ''}`,
  ];
  if (state.errors.length) lines.push('error: ' + state.errors[state.errors.length - 1]);
  hud.textContent = lines.join('\n');
  document.title = `empose viewer: ${state.poses} poses, skeleton off by ${(state.skeletonError ?? NaN).toFixed(4)} m`;
}

function connect(port) {
  const ws = new WebSocket(`ws://${window.location.hostname}:${port}/`);
  ws.onopen = () => { state.connected = true; };
  ws.onclose = () => { state.connected = false; setTimeout(() => connect(port), 1000); };
  ws.onmessage = (ev) => {
    const m = JSON.parse(ev.data);
    if (m.type === 'hello') {
      state.hello = m;
      bindBones();
    } else if (m.type === 'pose') {
      state.poses += 1;
      windowPoses += 1;
      latencies.push(m.latency_us);
      state.dropped = m.dropped;
      state.lastSeq = m.seq;
      lastPose = m;
      if (!state.paused) apply(m);
      if (shapeMoved(m.betas) && !bodyLoading && performance.now() - bodyAsked > 2000) loadBody(meanBetas);
    }
  };
}

document.getElementById('pause').addEventListener('click', (e) => {
  state.paused = !state.paused;
  e.target.textContent = state.paused ? 'Resume' : 'Pause';
});

fetch('/config.json')
  .then((r) => r.json())
  .then((c) => connect(c.ws_port))
  .catch((e) => state.errors.push('config.json: ' + e));

renderer.setAnimationLoop(() => {
  controls.update();
  updateHud();
  renderer.render(scene, camera);
});
