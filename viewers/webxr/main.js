// softtwin's WebXR page: the gateway's WebSocket (ws://<host>/ws) -> the rig's bones -> three.js.
// Query parameters: robot=<id> (default: the first robot whose rig arrives), alpha=<0..1> (the
// interpolation fraction per frame, default 0.3), ws=<url> (default: this host's /ws).
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { parseArmature, parseTopic, stepToward } from './twin.js';

const params = new URLSearchParams(location.search);
const wantedRobot = params.get('robot');
const alphaParam = Number.parseFloat(params.get('alpha') ?? '0.3');
const alpha = Number.isFinite(alphaParam) && alphaParam > 0 ? Math.min(alphaParam, 1) : 0.3;
const wsUrl = params.get('ws') ?? `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws`;

// What the page is doing, for people (the status line) and for tests (window.softtwinStats).
const stats = {
  connected: false, connects: 0, messages: 0, poses: 0, applied: 0, badMessages: 0, lastSeq: null,
  lastStampNs: null, robot: wantedRobot, gatewayState: null, rigLoaded: false, bones: 0,
  unknownBones: 0, xrMode: null, lastError: null, frames: 0, alpha,
};
window.softtwinStats = stats;

const statusLine = document.getElementById('status');
const xrButton = document.getElementById('xr-button');

const renderer = new THREE.WebGLRenderer({ antialias: true, alpha: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.xr.enabled = true;
document.body.appendChild(renderer.domElement);

const scene = new THREE.Scene();
const background = new THREE.Color(0x1d2126);
scene.background = background;
scene.add(new THREE.HemisphereLight(0xffffff, 0x445566, 2.0));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(0.3, 0.6, 1.0);
scene.add(sun);

const camera = new THREE.PerspectiveCamera(40, window.innerWidth / window.innerHeight, 0.005, 20);
camera.position.set(0.06, 0.02, 0.35);
const controls = new OrbitControls(camera, renderer.domElement);
controls.target.set(0.06, 0.02, 0);
controls.update();

// The twin sits in a holder so that an XR session can place it in front of the viewer.
const holder = new THREE.Group();
scene.add(holder);
let bonesByName = new Map();
let latestTargets = null;
let loadingRobot = null;

function showStatus() {
  const parts = [stats.connected ? 'connected' : 'not connected', `robot ${stats.robot ?? '?'}`,
    `${stats.poses} poses`, stats.rigLoaded ? `${stats.bones} bones` : 'no rig yet'];
  if (stats.gatewayState) parts.push(`gateway ${stats.gatewayState}`);
  if (stats.xrMode) parts.push(`view ${stats.xrMode}`);
  if (stats.lastError) parts.push(stats.lastError);
  statusLine.textContent = parts.join(' · ');
}

// Frame the rig and, when the gateway sends it, the box the body covers over its whole bending range
// (mesh.bend_box_m, glTF frame): the eye on +z, perpendicular to the bending plane (x-y), far enough for
// that box to fit both fields of view, so the tip stays in the page when the finger bends.
let framedOn = null;
function frameModel(object, bendBox) {
  framedOn = [object, bendBox];
  object.updateMatrixWorld(true);
  const box = new THREE.Box3().setFromObject(object);
  if (bendBox && Array.isArray(bendBox.min) && Array.isArray(bendBox.max)) {
    const bend = new THREE.Box3(new THREE.Vector3(...bendBox.min), new THREE.Vector3(...bendBox.max));
    box.union(bend.applyMatrix4(object.matrixWorld));
  }
  if (box.isEmpty()) return;
  const centre = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3());
  const tanV = Math.tan(THREE.MathUtils.degToRad(camera.fov) / 2);
  const tanH = tanV * camera.aspect;
  const margin = 1.15;
  const distance = margin * Math.max(size.y / 2 / tanV, size.x / 2 / tanH) + size.z / 2;
  const extent = Math.max(size.length(), 1e-6);
  controls.target.copy(centre);
  camera.position.set(centre.x, centre.y, centre.z + distance);
  stats.framed = { min: box.min.toArray(), max: box.max.toArray(), distance, bendRange: Boolean(bendBox) };
  camera.near = extent / 100;
  camera.far = extent * 100;
  camera.updateProjectionMatrix();
  controls.update();
}

function loadRig(robot, path, bendBox) {
  if (loadingRobot === robot) return;
  loadingRobot = robot;
  new GLTFLoader().load(path, (gltf) => {
    holder.clear();
    holder.add(gltf.scene);
    bonesByName = new Map();
    gltf.scene.traverse((node) => {
      if (node.isBone) bonesByName.set(node.name, node);
      if (node.isSkinnedMesh) node.frustumCulled = false; // bounds are the rest pose's
    });
    stats.rigLoaded = true;
    stats.bones = bonesByName.size;
    frameModel(gltf.scene, bendBox);
    showStatus();
  }, undefined, (err) => {
    loadingRobot = null;
    stats.lastError = `cannot load ${path}: ${err?.message ?? err}`;
    showStatus();
  });
}

function onMessage(text) {
  stats.messages += 1;
  let frame;
  try {
    frame = JSON.parse(text);
    const topic = parseTopic(frame.topic);
    if (!topic) return; // another topic: not ours to show
    if (stats.robot === null && topic.kind === 'rig') stats.robot = topic.robot;
    if (topic.robot !== stats.robot) return;
    if (topic.kind === 'rig') {
      const path = frame.payload?.mesh?.path;
      if (typeof path !== 'string' || !path.startsWith('/')) throw new Error('rig message without a mesh path');
      loadRig(topic.robot, path, frame.payload?.mesh?.bend_box_m);
    } else if (topic.kind === 'status') {
      stats.gatewayState = String(frame.payload?.state);
    } else {
      const pose = parseArmature(frame.payload);
      latestTargets = pose.targets;
      stats.poses += 1;
      stats.lastSeq = pose.seq;
      stats.lastStampNs = pose.stampNs.toString();
    }
  } catch (err) {
    stats.badMessages += 1;
    stats.lastError = `bad message: ${err.message}`;
  }
  showStatus();
}

let retryMs = 500;
function connect() {
  const ws = new WebSocket(wsUrl);
  ws.onopen = () => {
    stats.connected = true;
    stats.connects += 1;
    retryMs = 500;
    showStatus();
  };
  ws.onmessage = (event) => onMessage(event.data);
  ws.onclose = () => {
    stats.connected = false;
    showStatus();
    setTimeout(connect, retryMs);
    retryMs = Math.min(retryMs * 2, 5000);
  };
}

function render() {
  if (latestTargets) {
    let unknown = 0;
    for (const [name, target] of latestTargets) {
      const bone = bonesByName.get(name) ?? bonesByName.get(THREE.PropertyBinding.sanitizeNodeName(name));
      if (bone) stepToward(bone, target, alpha, THREE);
      else unknown += 1;
    }
    if (bonesByName.size) {
      stats.unknownBones = unknown;
      stats.applied += 1;
    }
  }
  stats.frames += 1;
  renderer.render(scene, camera);
}

// Local bone transforms by name (glTF frame, metres), for tests and the console.
window.softtwinBones = () => Object.fromEntries([...bonesByName].map(([name, bone]) => [name, {
  p: bone.position.toArray(), q: bone.quaternion.toArray(),
}]));

async function chooseView() {
  let mode = 'inline';
  if (navigator.xr) {
    try {
      if (await navigator.xr.isSessionSupported('immersive-ar')) mode = 'immersive-ar';
      else if (await navigator.xr.isSessionSupported('immersive-vr')) mode = 'immersive-vr';
    } catch (err) {
      stats.lastError = `WebXR: ${err.message}`;
    }
  }
  stats.xrMode = mode;
  if (mode !== 'inline') {
    xrButton.textContent = mode === 'immersive-ar' ? 'Enter AR' : 'Enter VR';
    xrButton.hidden = false;
    xrButton.onclick = () => startSession(mode);
  }
  showStatus();
}

async function startSession(mode) {
  try {
    const session = await navigator.xr.requestSession(mode, { optionalFeatures: ['local-floor'] });
    scene.background = mode === 'immersive-ar' ? null : background; // AR: the room behind
    holder.position.set(0, -0.1, -0.4); // a hand's length in front of the head
    await renderer.xr.setSession(session);
    session.addEventListener('end', () => {
      scene.background = background;
      holder.position.set(0, 0, 0);
    });
  } catch (err) {
    stats.lastError = `cannot start ${mode}: ${err.message}`;
    showStatus();
  }
}

window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
  if (framedOn) frameModel(...framedOn);
});

if (wantedRobot) loadRig(wantedRobot, `/rig/${encodeURIComponent(wantedRobot)}.glb`);
renderer.setAnimationLoop(render);
chooseView();
connect();
showStatus();
