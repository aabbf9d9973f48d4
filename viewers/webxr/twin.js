// The page's pure part: the wire format (viewers/PROTOCOL.md) into glTF-frame bone targets, and the
// per-frame interpolation toward them. No DOM, no WebSocket: main.js does the I/O.

// softtwin base frame -> glTF frame of the rig's .glb: p_gltf = 0.001 * SOFTTWIN_TO_GLTF @ p_mm
// (softtwin.skin.gltf, the identity there). Messages carry metres already.
export const SOFTTWIN_TO_GLTF = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];

function rotate(m, v) {
  return [
    m[0][0] * v[0] + m[0][1] * v[1] + m[0][2] * v[2],
    m[1][0] * v[0] + m[1][1] * v[1] + m[1][2] * v[2],
    m[2][0] * v[0] + m[2][1] * v[1] + m[2][2] * v[2],
  ];
}

// Unity (left-handed, Y up, m) -> softtwin (right-handed, m): the inverse of the gateway's
// (x, y, z) -> (-y, z, x) and (qx, qy, qz, qw) -> (qy, -qz, -qx, qw).
export function unityToSofttwinPosition(p) {
  return [p.z, -p.x, p.y];
}

export function unityToSofttwinQuaternion(q) {
  return [-q.z, q.x, -q.y, q.w];
}

// A local pose of the wire format -> {p: [x, y, z], q: [x, y, z, w]} in the glTF frame.
// SOFTTWIN_TO_GLTF is a proper rotation, so a local transform converts by conjugation:
// translation C t, quaternion vector part C v.
export function unityPoseToGltf(pose) {
  const p = rotate(SOFTTWIN_TO_GLTF, unityToSofttwinPosition(pose.position));
  const q = unityToSofttwinQuaternion(pose.orientation);
  const v = rotate(SOFTTWIN_TO_GLTF, q);
  const n = Math.hypot(v[0], v[1], v[2], q[3]);
  return { p, q: [v[0] / n, v[1] / n, v[2] / n, q[3] / n] };
}

function finite3(o, keys) {
  return o !== null && typeof o === 'object' && keys.every((k) => Number.isFinite(o[k]));
}

// The robot id of a topic softtwin/<robot>/<kind>, and its kind; null for anything else.
export function parseTopic(topic) {
  if (typeof topic !== 'string') return null;
  const m = /^softtwin\/([a-z0-9_-]{1,64})\/(armature|rig|status)$/.exec(topic);
  return m ? { robot: m[1], kind: m[2] } : null;
}

// An armature payload -> {seq, stampNs, targets: Map(name -> {p, q})}; throws on anything that
// does not follow the format (so one bad message is counted and dropped, never half-applied).
export function parseArmature(payload) {
  if (payload === null || typeof payload !== 'object') throw new Error('armature payload is not an object');
  const { header, name, poses } = payload;
  if (!header || !Number.isFinite(header.seq) || !header.stamp) throw new Error('armature header is incomplete');
  if (!Array.isArray(name) || !Array.isArray(poses) || name.length !== poses.length || name.length === 0) {
    throw new Error('armature name and poses must be non-empty arrays of one length');
  }
  const targets = new Map();
  poses.forEach((pose, i) => {
    if (typeof name[i] !== 'string') throw new Error(`bone ${i} has no name`);
    if (!pose || !finite3(pose.position, ['x', 'y', 'z']) || !finite3(pose.orientation, ['x', 'y', 'z', 'w'])) {
      throw new Error(`pose of ${name[i]} is incomplete or not finite`);
    }
    targets.set(name[i], unityPoseToGltf(pose));
  });
  const stampNs = BigInt(header.stamp.secs) * 1000000000n + BigInt(header.stamp.nsecs);
  return { seq: header.seq, stampNs, targets };
}

// One frame of interpolation (DTStacks' actuator: a fixed fraction toward the latest target,
// timestamps ignored). bone: a three.js Object3D; target: {p, q}; alpha in (0, 1], 1 = snap.
export function stepToward(bone, target, alpha, THREE) {
  const p = new THREE.Vector3(target.p[0], target.p[1], target.p[2]);
  const q = new THREE.Quaternion(target.q[0], target.q[1], target.q[2], target.q[3]);
  if (alpha >= 1) {
    bone.position.copy(p);
    bone.quaternion.copy(q);
  } else {
    bone.position.lerp(p, alpha);
    bone.quaternion.slerp(q, alpha);
  }
}
