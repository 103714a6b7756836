"""Skinning weights for the mannequin and writing a rigged body as binary glTF (pygltflib), so that
the C++ skinned-body importer reads the project's body the same way it reads CesiumMan or a user's
FBX/GLB."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib

from pb4u.assets import mannequin as mq

#: which body primitive belongs to which joint's bone (see mannequin.body_parts for the order)
def _bone_parts() -> dict[str, list]:
    torso = mq.torso_parts()
    bones: dict[str, list] = {"chest": [torso[0]], "spine": [torso[1]], "pelvis": [torso[2]]}
    body = mq.body_parts()
    bones["neck"], bones["head"] = [body[3]], [body[4]]
    for side, k in ((1.0, "l"), (-1.0, "r")):
        bones["chest"] += mq.shoulder_parts(side)
        upper, fore, hand = mq.arm_parts(side)
        thigh, shin, foot = mq.leg_parts(side)
        bones[f"shoulder_{k}"], bones[f"elbow_{k}"], bones[f"wrist_{k}"] = [upper], [fore], [hand]
        bones[f"hip_{k}"], bones[f"knee_{k}"], bones[f"ankle_{k}"] = [thigh], [shin], [foot]
    return bones


def joint_names() -> list[str]:
    """Joint names in skeleton order (parents first)."""
    return list(mq.JOINTS)


def skin_weights(vertices: np.ndarray, sharpness: float = 0.012, influences: int = 4):
    """(V×4) joint indices and weights: a softmax over the bones of the distance from each vertex to
    the surface of the primitives that make each bone's part of the body."""
    names = joint_names()
    bones = _bone_parts()
    p = np.asarray(vertices, np.float64)
    d = np.full((len(p), len(names)), np.inf)
    for j, name in enumerate(names):
        if name in bones:
            d[:, j] = np.min(np.stack([part.distance(p) for part in bones[name]]), axis=0)
    order = np.argsort(d, axis=1)[:, :influences]
    near = np.take_along_axis(d, order, axis=1)
    w = np.exp(-(near - near[:, :1]) / sharpness)
    w[~np.isfinite(near)] = 0.0
    w /= w.sum(1, keepdims=True)
    return order.astype(np.uint16), w.astype(np.float32)


def _add_view(blob: bytearray, gltf: pygltflib.GLTF2, data: np.ndarray, target: int | None) -> int:
    while len(blob) % 4:
        blob.append(0)
    offset = len(blob)
    blob.extend(np.ascontiguousarray(data).tobytes())
    gltf.bufferViews.append(pygltflib.BufferView(buffer=0, byteOffset=offset, byteLength=data.nbytes, target=target))
    return len(gltf.bufferViews) - 1


def _add_accessor(gltf, view, component, count, kind, lo=None, hi=None) -> int:
    gltf.accessors.append(pygltflib.Accessor(bufferView=view, componentType=component, count=count, type=kind,
                                             min=lo, max=hi))
    return len(gltf.accessors) - 1


def _add_animation(gltf, blob: bytearray, names: list[str], name: str, tracks: dict[str, dict]) -> None:
    """Linear translation and rotation channels of each animated joint."""
    animation = pygltflib.Animation(name=name, samplers=[], channels=[])
    for joint, track in tracks.items():
        for path, times_key, values_key, kind in (("translation", "translation_times", "translations", pygltflib.VEC3),
                                                  ("rotation", "rotation_times", "rotations", pygltflib.VEC4)):
            times = np.asarray(track[times_key], np.float32)
            if len(times) == 0:
                continue
            values = np.asarray(track[values_key], np.float32)
            t_acc = _add_accessor(gltf, _add_view(blob, gltf, times, None), pygltflib.FLOAT, len(times),
                                  pygltflib.SCALAR, [float(times.min())], [float(times.max())])
            v_acc = _add_accessor(gltf, _add_view(blob, gltf, values, None), pygltflib.FLOAT, len(values), kind)
            animation.samplers.append(pygltflib.AnimationSampler(input=t_acc, output=v_acc, interpolation="LINEAR"))
            animation.channels.append(pygltflib.AnimationChannel(
                sampler=len(animation.samplers) - 1,
                target=pygltflib.AnimationChannelTarget(node=names.index(joint), path=path)))
    gltf.animations.append(animation)


def write_rigged_glb(path: str | Path, vertices: np.ndarray, faces: np.ndarray,
                     joints: dict[str, tuple[str | None, tuple[float, float, float]]] | None = None,
                     weights: tuple[np.ndarray, np.ndarray] | None = None,
                     animations: list[tuple[str, dict[str, dict]]] | None = None) -> None:
    """Writes a skinned body: one node per joint (translation only, rest = bind pose), a skin with
    inverse bind matrices, the mesh with JOINTS_0/WEIGHTS_0, and optional animations, each a name and
    per-joint keyframes as returned by pb4u_cpp.Animation.track. Written whole or not at all."""
    joints = joints or mq.JOINTS
    names = list(joints)
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.uint32)
    joint_index, joint_weight = weights if weights is not None else skin_weights(v)
    world = {n: np.asarray(joints[n][1], np.float32) for n in names}
    gltf = pygltflib.GLTF2(asset=pygltflib.Asset(generator="pb4u.assets", version="2.0"))
    blob = bytearray()
    for n in names:
        parent = joints[n][0]
        local = world[n] - (world[parent] if parent else 0.0)
        gltf.nodes.append(pygltflib.Node(name=n, translation=[float(x) for x in local], children=[]))
    for i, n in enumerate(names):
        parent = joints[n][0]
        if parent:
            gltf.nodes[names.index(parent)].children.append(i)
    inverse_bind = np.stack([np.eye(4, dtype=np.float32) for _ in names])
    for i, n in enumerate(names):
        inverse_bind[i, :3, 3] = -world[n]
    ibm = _add_accessor(gltf, _add_view(blob, gltf, inverse_bind.transpose(0, 2, 1).reshape(-1), None),
                        pygltflib.FLOAT, len(names), pygltflib.MAT4)
    positions = _add_accessor(gltf, _add_view(blob, gltf, v, pygltflib.ARRAY_BUFFER), pygltflib.FLOAT, len(v),
                              pygltflib.VEC3, v.min(0).tolist(), v.max(0).tolist())
    joints0 = _add_accessor(gltf, _add_view(blob, gltf, joint_index.astype(np.uint16), pygltflib.ARRAY_BUFFER),
                            pygltflib.UNSIGNED_SHORT, len(v), pygltflib.VEC4)
    weights0 = _add_accessor(gltf, _add_view(blob, gltf, joint_weight.astype(np.float32), pygltflib.ARRAY_BUFFER),
                             pygltflib.FLOAT, len(v), pygltflib.VEC4)
    indices = _add_accessor(gltf, _add_view(blob, gltf, f.reshape(-1), pygltflib.ELEMENT_ARRAY_BUFFER),
                            pygltflib.UNSIGNED_INT, f.size, pygltflib.SCALAR)
    gltf.meshes.append(pygltflib.Mesh(name="body", primitives=[pygltflib.Primitive(
        attributes=pygltflib.Attributes(POSITION=positions, JOINTS_0=joints0, WEIGHTS_0=weights0), indices=indices)]))
    gltf.skins.append(pygltflib.Skin(name="mannequin", joints=list(range(len(names))), inverseBindMatrices=ibm,
                                     skeleton=0))
    gltf.nodes.append(pygltflib.Node(name="body", mesh=0, skin=0))
    for name, tracks in animations or []:
        _add_animation(gltf, blob, names, name, tracks)
    roots = [i for i, n in enumerate(names) if joints[n][0] is None]
    gltf.scenes.append(pygltflib.Scene(nodes=roots + [len(gltf.nodes) - 1]))
    gltf.scene = 0
    gltf.buffers.append(pygltflib.Buffer(byteLength=len(blob)))
    gltf.set_binary_blob(bytes(blob))
    target = Path(path)
    tmp = target.with_name(target.name + ".tmp")
    gltf.save_binary(str(tmp))
    tmp.replace(target)


# ---- rigging a user's body: the mannequin's skeleton fitted to it, nearest-bone weights ----------

_MANNEQUIN_LO = np.array([-0.701, 0.013, -0.115])
_MANNEQUIN_HI = np.array([0.701, 1.73, 0.167])
_LIMB_JOINTS = ("elbow", "wrist", "knee", "ankle")


def _bone_direction(joints: dict, name: str) -> np.ndarray:
    parent = joints[name][0]
    d = np.asarray(joints[name][1]) - np.asarray(joints[parent][1])
    return d / np.linalg.norm(d)


def fit_skeleton(vertices: np.ndarray) -> dict[str, tuple[str | None, tuple[float, float, float]]]:
    """Fits the mannequin's skeleton to an A-pose body facing +z, y up: the joints are first placed
    by the bounding boxes, then each limb joint (elbow, wrist, knee, ankle) and the height of each
    torso joint's cross-section are moved to the centroid of the body's cross-section there."""
    v = np.asarray(vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    scale = (hi - lo) / (_MANNEQUIN_HI - _MANNEQUIN_LO)
    scale[2] = scale[1]  # depth follows height, not the (arm-dominated) box depth
    centre_z = np.median(v[:, 2])
    fitted = {}
    for name, (parent, p) in mq.JOINTS.items():
        g = lo + (np.asarray(p) - _MANNEQUIN_LO) * scale
        g[2] = centre_z + (p[2] - 0.0) * scale[2]
        fitted[name] = (parent, tuple(float(x) for x in g))
    for name in fitted:
        parent, g = fitted[name]
        g = np.asarray(g)
        if name.split("_")[0] in _LIMB_JOINTS:
            d = _bone_direction(fitted, name)
            near = (np.abs((v - g) @ d) < 0.012) & (np.linalg.norm(v - g, axis=1) < 0.12 * scale[1])
        elif parent is None or name in ("spine", "chest", "neck", "head"):
            near = (np.abs(v[:, 1] - g[1]) < 0.01) & (np.abs(v[:, 0] - g[0]) < 0.12 * scale[0])
        else:
            continue
        if near.sum() >= 8:
            c = v[near].mean(0)
            g = c if name.split("_")[0] in _LIMB_JOINTS else np.array([g[0], g[1], c[2]])
        fitted[name] = (parent, tuple(float(x) for x in g))
    return fitted


def _bone_segments(joints: dict, vertices: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each joint's bone as a segment: to its main child, or to the body's extremity for the ends."""
    pos = {n: np.asarray(p) for n, (_, p) in joints.items()}
    main_child = {"pelvis": "spine", "spine": "chest", "chest": "neck", "neck": "head"}
    for k in ("l", "r"):
        main_child.update({f"shoulder_{k}": f"elbow_{k}", f"elbow_{k}": f"wrist_{k}",
                           f"hip_{k}": f"knee_{k}", f"knee_{k}": f"ankle_{k}"})
    segments = {n: (pos[n], pos[c]) for n, c in main_child.items()}
    v = np.asarray(vertices, np.float64)
    segments["head"] = (pos["head"], np.array([pos["head"][0], v[:, 1].max(), pos["head"][2]]))
    for k in ("l", "r"):
        d = pos[f"wrist_{k}"] - pos[f"elbow_{k}"]
        d /= np.linalg.norm(d)
        reach = ((v - pos[f"wrist_{k}"]) @ d).max()
        segments[f"wrist_{k}"] = (pos[f"wrist_{k}"], pos[f"wrist_{k}"] + max(reach, 0.05) * d)
        low = v[:, 1].min()
        toe = v[(v[:, 1] < low + 0.03) & (np.sign(v[:, 0]) == (1 if k == "l" else -1))]
        tip = toe[np.argmax(toe[:, 2])] if len(toe) else pos[f"ankle_{k}"] + np.array([0, -0.05, 0.15])
        segments[f"ankle_{k}"] = (pos[f"ankle_{k}"], tip)
    return segments


def nearest_bone_weights(vertices: np.ndarray, joints: dict, sharpness: float = 0.015, influences: int = 4):
    """(V×4) joint indices and weights from the distance of each vertex to each bone segment: a
    softmax over the nearest bones, so joints blend smoothly."""
    names = list(joints)
    segments = _bone_segments(joints, vertices)
    p = np.asarray(vertices, np.float64)
    d = np.full((len(p), len(names)), np.inf)
    for j, name in enumerate(names):
        a, b = segments[name]
        ab = b - a
        t = np.clip(((p - a) @ ab) / max(ab @ ab, 1e-12), 0.0, 1.0)
        d[:, j] = np.linalg.norm(p - (a + t[:, None] * ab), axis=1)
    order = np.argsort(d, axis=1)[:, :influences]
    near = np.take_along_axis(d, order, axis=1)
    w = np.exp(-(near - near[:, :1]) / sharpness)
    w /= w.sum(1, keepdims=True)
    return order.astype(np.uint16), w.astype(np.float32)


def rig_body(path_in, path_out) -> dict:
    """Rigs a user's A-pose body mesh with the fitted mannequin skeleton and writes a skinned GLB."""
    import pb4u_cpp

    mesh = pb4u_cpp.load_mesh(path_in)
    joints = fit_skeleton(mesh.vertices)
    write_rigged_glb(path_out, mesh.vertices, mesh.faces, joints, nearest_bone_weights(mesh.vertices, joints))
    return joints
