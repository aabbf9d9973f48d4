"""glTF 2.0 binary (``.glb``) export and import of a skinned rig.

Written and read with the standard library and numpy (the glb container is a 12-byte header, a
JSON chunk and a BIN chunk); no glTF library is needed.

Units and axes. glTF uses metres and a right-handed frame with +Y up (+Z forward, -X right).
The softtwin base frame (x along the actuator at rest, y toward the bending side, z = x cross y,
mm) maps onto it with the proper rotation ``SOFTTWIN_TO_GLTF`` and a scale of 0.001:

    p_gltf = 0.001 * SOFTTWIN_TO_GLTF @ p_softtwin

The default rotation is the identity: glTF +X is the actuator's axis (base at the origin, tip at
+X), glTF +Y (up) is the bending side, the flat inextensible layer on top of the body facing up,
and glTF +Z is softtwin z. An actuator imported in Blender (which turns glTF +Y up into its +Z up)
or Unity thus lies along X, body below the layer, and curls upward when it bends. Transforms are
converted as ``T' = [[C R C^T, 0.001 C t], [0, 1]]``, the same for bind and inverse bind matrices;
``import_glb`` applies the inverse, so a round trip is exact up to float32 storage.

What the file holds: one mesh (POSITION, NORMAL, JOINTS_0 as unsigned byte or short,
WEIGHTS_0 as float, uint32 indices), one skin (joints in the rig's bone order, float
inverseBindMatrices), one node per bone with its bind pose as local translation and rotation
relative to its parent (the hierarchy follows the profile's parents), and a mesh node that uses
the skin. ``import_glb`` reads any skinned glb (the first node that has both a mesh and a skin,
all its triangle primitives; JOINTS_1/WEIGHTS_1 are merged and the 4 largest influences kept);
anything it cannot use raises ``GltfError`` with the reason.
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path

import numpy as np

from softtwin.errors import SofttwinError
from softtwin.shape.armature import matrix_quaternions
from softtwin.skin.rig import Rig, RigError, normalize_influences

SOFTTWIN_TO_GLTF = np.eye(3)
MM_TO_M = 0.001

GLB_MAGIC = b"glTF"
CHUNK_JSON = 0x4E4F534A
CHUNK_BIN = 0x004E4942
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_COMPONENT_OF = {np.dtype(v): k for k, v in _COMPONENTS.items()}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


class GltfError(SofttwinError, ValueError):
    """A file that is not a glTF 2.0 binary, or not a skinned one this reader can use."""


# -- conversions -----------------------------------------------------------------------------------
def _check_rotation(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    if c.shape != (3, 3) or not np.allclose(c @ c.T, np.eye(3), atol=1e-9) or np.linalg.det(c) < 0:
        raise ValueError("the axis conversion must be a proper rotation (3 x 3, orthonormal, det +1)")
    return c


def _transforms_to_gltf(m: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.array(m, dtype=np.float64)
    out[..., :3, :3] = c @ m[..., :3, :3] @ c.T
    out[..., :3, 3] = MM_TO_M * (m[..., :3, 3] @ c.T)
    return out


def _transforms_from_gltf(m: np.ndarray, c: np.ndarray) -> np.ndarray:
    out = np.array(m, dtype=np.float64)
    out[..., :3, :3] = c.T @ m[..., :3, :3] @ c
    out[..., :3, 3] = (m[..., :3, 3] @ c) / MM_TO_M
    return out


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (N, 3) float32 (a unit +y where a vertex has no face)."""
    v = np.asarray(vertices, dtype=np.float64)
    t = np.asarray(triangles, dtype=np.intp)
    fn = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, t[:, k], fn)
    length = np.linalg.norm(n, axis=1)
    bad = length < 1e-20
    n[bad] = (0.0, 1.0, 0.0)
    length[bad] = 1.0
    return (n / length[:, None]).astype(np.float32)


# -- export ----------------------------------------------------------------------------------------
class _Builder:
    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array)
        while len(self.blob) % 4:
            self.blob.append(0)
        view = {"buffer": 0, "byteOffset": len(self.blob), "byteLength": a.nbytes}
        if target is not None:
            view["target"] = target
        self.blob += a.tobytes()
        self.views.append(view)
        count = a.shape[0] if kind != "SCALAR" else a.size
        acc = {"bufferView": len(self.views) - 1, "componentType": _COMPONENT_OF[a.dtype], "count": int(count),
               "type": kind}
        if minmax:
            flat = a.reshape(count, -1)
            acc["min"] = [float(x) for x in flat.min(axis=0)]
            acc["max"] = [float(x) for x in flat.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def rig_to_glb_bytes(rig: Rig, axes=SOFTTWIN_TO_GLTF) -> bytes:
    """The rig as a glTF 2.0 binary (see the module docstring for units and axes)."""
    c = _check_rotation(axes)
    pos = (MM_TO_M * (rig.rest_positions_mm.astype(np.float64) @ c.T)).astype(np.float32)
    normals = vertex_normals(pos, rig.triangles)
    joint_type = np.uint8 if rig.n_bones <= 256 else np.uint16
    inv_bind = _transforms_to_gltf(rig.inverse_bind, c)
    bind = np.linalg.inv(inv_bind)
    b = _Builder()
    a_pos = b.add(pos, "VEC3", ARRAY_BUFFER, minmax=True)
    a_nrm = b.add(normals, "VEC3", ARRAY_BUFFER)
    a_jnt = b.add(rig.joints.astype(joint_type), "VEC4", ARRAY_BUFFER)
    a_wgt = b.add(rig.weights.astype(np.float32), "VEC4", ARRAY_BUFFER)
    a_idx = b.add(rig.triangles.astype(np.uint32).ravel(), "SCALAR", ELEMENT_ARRAY_BUFFER, minmax=True)
    # glTF matrices are column-major
    a_ibm = b.add(inv_bind.transpose(0, 2, 1).reshape(-1, 16).astype(np.float32), "MAT4")
    nodes: list[dict] = []
    children: dict[int, list[int]] = {i: [] for i in range(rig.n_bones)}
    for i, p in enumerate(rig.parents):
        if p >= 0:
            children[p].append(i)
    for i, name in enumerate(rig.bone_names):
        p = rig.parents[i]
        local = bind[i] if p < 0 else np.linalg.inv(bind[p]) @ bind[i]
        node = {"name": name, "translation": [float(x) for x in local[:3, 3]],
                "rotation": [float(x) for x in matrix_quaternions(local[None, :3, :3])[0]]}
        if children[i]:
            node["children"] = children[i]
        nodes.append(node)
    roots = [i for i, p in enumerate(rig.parents) if p < 0]
    mesh_node = len(nodes)
    nodes.append({"name": rig.name, "mesh": 0, "skin": 0})
    doc = {
        "asset": {"version": "2.0", "generator": "softtwin",
                  "extras": {"softtwin": {"units": "m (softtwin mm * 0.001)",
                                          "axes": [[float(x) for x in row] for row in c],
                                          "axes_note": "p_gltf = 0.001 * axes @ p_softtwin_base_frame"}}},
        "scene": 0,
        "scenes": [{"name": rig.name, "nodes": [mesh_node] + roots}],
        "nodes": nodes,
        "meshes": [{"name": rig.name, "primitives": [{
            "attributes": {"POSITION": a_pos, "NORMAL": a_nrm, "JOINTS_0": a_jnt, "WEIGHTS_0": a_wgt},
            "indices": a_idx, "material": 0, "mode": 4}]}],
        "materials": [{"name": "softtwin-body", "doubleSided": False,
                       "pbrMetallicRoughness": {"baseColorFactor": [0.85, 0.55, 0.35, 1.0],
                                                "metallicFactor": 0.0, "roughnessFactor": 0.6}}],
        "skins": [{"name": rig.name, "joints": list(range(rig.n_bones)), "inverseBindMatrices": a_ibm,
                   "skeleton": roots[0]}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": len(b.blob)}],
    }
    while len(b.blob) % 4:
        b.blob.append(0)
    doc["buffers"][0]["byteLength"] = len(b.blob)
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(b.blob)
    return b"".join((struct.pack("<4sII", GLB_MAGIC, 2, total), struct.pack("<II", len(js), CHUNK_JSON), js,
                     struct.pack("<II", len(b.blob), CHUNK_BIN), bytes(b.blob)))


def export_glb(rig: Rig, path, axes=SOFTTWIN_TO_GLTF) -> Path:
    """Write the rig to ``path`` (.glb); returns the path."""
    path = Path(path)
    path.write_bytes(rig_to_glb_bytes(rig, axes))
    return path


# -- import ----------------------------------------------------------------------------------------
def _parse_glb(data: bytes) -> tuple[dict, bytes | None]:
    if len(data) < 20:
        raise GltfError(f"not a glb: {len(data)} bytes is shorter than a glb header")
    magic, version, length = struct.unpack_from("<4sII", data, 0)
    if magic != GLB_MAGIC:
        raise GltfError(f"not a glb: the file starts with {magic!r}, not b'glTF'")
    if version != 2:
        raise GltfError(f"glb container version {version}: only glTF 2.0 is supported")
    if length > len(data):
        raise GltfError(f"truncated glb: the header says {length} bytes, the file has {len(data)}")
    offset = 12
    doc = None
    binary = None
    while offset + 8 <= length:
        clen, ctype = struct.unpack_from("<II", data, offset)
        offset += 8
        if offset + clen > length:
            raise GltfError(f"truncated glb: a chunk of {clen} bytes runs past the end of the file")
        chunk = data[offset:offset + clen]
        offset += clen + (-clen % 4)
        if ctype == CHUNK_JSON and doc is None:
            try:
                doc = json.loads(chunk.decode("utf-8"))
            except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise GltfError(f"corrupt glb: the JSON chunk does not parse ({exc})") from None
        elif ctype == CHUNK_BIN and binary is None:
            binary = bytes(chunk)
    if not isinstance(doc, dict):
        raise GltfError("corrupt glb: no JSON chunk")
    version = str(doc.get("asset", {}).get("version", ""))
    if not version.startswith("2."):
        raise GltfError(f"glTF asset version {version or '(missing)'}: only 2.0 is supported")
    return doc, binary


class _Reader:
    def __init__(self, doc: dict, binary: bytes | None, base_dir: Path | None) -> None:
        self.doc = doc
        self.buffers: list[bytes] = []
        for i, buf in enumerate(doc.get("buffers", [])):
            uri = buf.get("uri")
            if uri is None:
                if binary is None:
                    raise GltfError(f"buffer {i} refers to the glb BIN chunk, which is missing")
                self.buffers.append(binary)
            elif uri.startswith("data:"):
                try:
                    self.buffers.append(base64.b64decode(uri.split(",", 1)[1]))
                except (IndexError, ValueError) as exc:
                    raise GltfError(f"buffer {i}: bad data URI ({exc})") from None
            elif base_dir is not None and (base_dir / uri).is_file():
                self.buffers.append((base_dir / uri).read_bytes())
            else:
                raise GltfError(f"buffer {i}: external file {uri!r} not found")

    def accessor(self, index: int) -> np.ndarray:
        try:
            acc = self.doc["accessors"][index]
            ctype = _COMPONENTS[acc["componentType"]]
            ncomp = _SIZES[acc["type"]]
            count = int(acc["count"])
        except (KeyError, IndexError, TypeError) as exc:
            raise GltfError(f"accessor {index} is malformed or missing ({exc})") from None
        if "sparse" in acc:
            raise GltfError(f"accessor {index} is sparse: not supported")
        dtype = np.dtype(ctype)
        if "bufferView" not in acc:
            return np.zeros((count, ncomp), dtype=dtype)
        try:
            view = self.doc["bufferViews"][acc["bufferView"]]
            buf = self.buffers[view["buffer"]]
        except (KeyError, IndexError, TypeError):
            raise GltfError(f"accessor {index}: its buffer view or buffer is missing") from None
        start = int(view.get("byteOffset", 0)) + int(acc.get("byteOffset", 0))
        elem = dtype.itemsize * ncomp
        stride = int(view.get("byteStride", 0)) or elem
        end = start + stride * (count - 1) + elem if count else start
        if end > int(view.get("byteOffset", 0)) + int(view["byteLength"]) or end > len(buf):
            raise GltfError(f"accessor {index} reads past the end of its buffer (truncated or corrupt file)")
        if stride == elem:
            out = np.frombuffer(buf, dtype=dtype, count=count * ncomp, offset=start).reshape(count, ncomp)
        else:
            rows = np.lib.stride_tricks.as_strided(
                np.frombuffer(buf, dtype=np.uint8, count=end - start, offset=start),
                shape=(count, elem), strides=(stride, 1))
            out = np.ascontiguousarray(rows).view(dtype).reshape(count, ncomp)
        if acc.get("normalized"):
            out = out.astype(np.float32) / np.float32(np.iinfo(dtype).max)
        return out


def _node_matrix(node: dict) -> np.ndarray:
    if "matrix" in node:
        return np.asarray(node["matrix"], dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    x, y, z, w = node.get("rotation", (0.0, 0.0, 0.0, 1.0))
    m[:3, :3] = [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                 [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                 [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]
    m[:3, :3] = m[:3, :3] * np.asarray(node.get("scale", (1.0, 1.0, 1.0)))[None, :]
    m[:3, 3] = node.get("translation", (0.0, 0.0, 0.0))
    return m


def rig_from_glb_bytes(data: bytes, axes=SOFTTWIN_TO_GLTF, name: str | None = None,
                       base_dir: Path | None = None) -> Rig:
    """A ``Rig`` from a skinned glTF 2.0 binary, converted into the softtwin base frame (mm)."""
    c = _check_rotation(axes)
    doc, binary = _parse_glb(bytes(data))
    reader = _Reader(doc, binary, base_dir)
    nodes = doc.get("nodes", [])
    skins = doc.get("skins", [])
    if not skins:
        raise GltfError("the glb has no skin: a rigged mesh needs skins[], JOINTS_0 and WEIGHTS_0")
    holder = next((n for n in nodes if "mesh" in n and "skin" in n), None)
    if holder is None:
        raise GltfError("no node uses both a mesh and a skin")
    try:
        skin = skins[holder["skin"]]
        mesh = doc["meshes"][holder["mesh"]]
        joint_nodes = [int(j) for j in skin["joints"]]
    except (KeyError, IndexError, TypeError) as exc:
        raise GltfError(f"malformed skin or mesh reference ({exc})") from None
    if not joint_nodes:
        raise GltfError("the skin has no joints")
    positions, tris, joints, weights = [], [], [], []
    offset = 0
    for k, prim in enumerate(mesh.get("primitives", [])):
        attrs = prim.get("attributes", {})
        if prim.get("mode", 4) != 4:
            raise GltfError(f"primitive {k}: mode {prim.get('mode')} is not TRIANGLES")
        if "POSITION" not in attrs:
            raise GltfError(f"primitive {k} has no POSITION")
        if "JOINTS_0" not in attrs or "WEIGHTS_0" not in attrs:
            raise GltfError(f"primitive {k} has no JOINTS_0/WEIGHTS_0: the mesh is not skinned")
        p = reader.accessor(attrs["POSITION"]).astype(np.float64)
        n = p.shape[0]
        sets = [(reader.accessor(attrs[f"JOINTS_{s}"]), reader.accessor(attrs[f"WEIGHTS_{s}"]))
                for s in range(8) if f"JOINTS_{s}" in attrs and f"WEIGHTS_{s}" in attrs]
        j = np.concatenate([s[0].astype(np.int64) for s in sets], axis=1)
        w = np.concatenate([s[1].astype(np.float64) for s in sets], axis=1)
        if j.shape[0] != n or w.shape[0] != n or p.shape[1] != 3:
            raise GltfError(f"primitive {k}: attribute counts or types do not match")
        if "indices" in prim:
            idx = reader.accessor(prim["indices"]).astype(np.int64).ravel()
        else:
            idx = np.arange(n)
        if idx.size % 3:
            raise GltfError(f"primitive {k}: {idx.size} indices is not a whole number of triangles")
        if idx.size and (idx.max() >= n or idx.min() < 0):
            raise GltfError(f"primitive {k}: an index refers to a vertex that does not exist")
        if j.size and (j.max() >= len(joint_nodes) or j.min() < 0):
            raise GltfError(f"primitive {k}: a joint index is not in the skin's {len(joint_nodes)} joints")
        positions.append(p)
        tris.append(idx.reshape(-1, 3) + offset)
        joints.append(j)
        weights.append(w)
        offset += n
    if not positions:
        raise GltfError("the skinned mesh has no primitives")
    width = max(j.shape[1] for j in joints)
    joints = [np.pad(j, ((0, 0), (0, width - j.shape[1]))) for j in joints]
    weights = [np.pad(w, ((0, 0), (0, width - w.shape[1]))) for w in weights]
    try:
        jn, wn = normalize_influences(np.concatenate(joints), np.concatenate(weights))
    except RigError as exc:
        raise GltfError(f"bad skin weights: {exc}") from None
    if "inverseBindMatrices" in skin:
        ibm = reader.accessor(skin["inverseBindMatrices"]).astype(np.float64)
        if ibm.shape != (len(joint_nodes), 16):
            raise GltfError("inverseBindMatrices needs one MAT4 per joint")
        ibm = ibm.reshape(-1, 4, 4).transpose(0, 2, 1)
    else:
        ibm = np.tile(np.eye(4), (len(joint_nodes), 1, 1))
    parent_of: dict[int, int] = {}
    for i, node in enumerate(nodes):
        for ch in node.get("children", []):
            parent_of[int(ch)] = i
    index_of = {node: i for i, node in enumerate(joint_nodes)}
    parents = []
    for jn_ in joint_nodes:
        p = parent_of.get(jn_)
        while p is not None and p not in index_of:
            p = parent_of.get(p)
        parents.append(-1 if p is None else index_of[p])
    names = []
    for i, jn_ in enumerate(joint_nodes):
        try:
            names.append(str(nodes[jn_].get("name") or f"joint_{i}"))
        except (IndexError, AttributeError):
            raise GltfError(f"skin joint {i} refers to node {jn_}, which does not exist") from None
    if len(set(names)) != len(names):
        names = [f"{n}_{i}" for i, n in enumerate(names)]
    rest = np.concatenate(positions) @ c / MM_TO_M
    try:
        return Rig(name=name or holder.get("name") or mesh.get("name") or "gltf-rig", bone_names=tuple(names),
                   parents=tuple(parents), rest_positions_mm=rest.astype(np.float32),
                   triangles=np.concatenate(tris).astype(np.uint32), joints=jn, weights=wn,
                   inverse_bind=_transforms_from_gltf(ibm, c))
    except RigError as exc:
        raise GltfError(f"the skinned mesh does not make a rig: {exc}") from None


def import_glb(path, axes=SOFTTWIN_TO_GLTF, name: str | None = None) -> Rig:
    """A ``Rig`` from a skinned ``.glb`` file (external buffers next to it are read too)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise GltfError(f"cannot read {path}: {exc.strerror or exc}") from None
    try:
        return rig_from_glb_bytes(data, axes, name, base_dir=path.parent)
    except GltfError as exc:
        raise GltfError(f"{path}: {exc}") from None
