"""Drop objects on a table and let them settle (pybullet, DIRECT mode, deterministic).

Frames: table frame, z up, table top at z = 0, metres. Collision shapes are the convex hulls of the
object meshes, so settled objects rest on (never in) the table; a final lift makes every vertex z >= 0.
"""

from __future__ import annotations

import numpy as np

from evaluator.synth.mesh import Mesh

#: half-size of the square area objects are dropped over (m)
DROP_HALF = 0.12
#: objects whose centre ends further than this from the table centre are removed (m)
KEEP_RADIUS = 0.30
TIMESTEP = 1.0 / 240.0


def _quat_to_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def settle(meshes: list[Mesh], rng: np.random.Generator, max_steps: int = 1500) -> tuple[list[int], np.ndarray]:
    """Drop ``meshes`` one above the other in random orientations and simulate until at rest.

    Returns ``(kept, poses)``: indices of the meshes still on the table and their (n,4,4) float64
    object->table poses, with every vertex at z >= 0.
    """
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        pb.setGravity(0, 0, -9.8, physicsClientId=cid)
        pb.setTimeStep(TIMESTEP, physicsClientId=cid)
        plane = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=cid)
        pb.createMultiBody(0, plane, basePosition=[0, 0, 0], physicsClientId=cid)
        bodies = []
        height = 0.0
        for mesh in meshes:
            shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=mesh.vertices.tolist(), physicsClientId=cid)
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            radius = float(np.linalg.norm(mesh.extent)) / 2
            height += radius
            pos = [float(rng.uniform(-DROP_HALF, DROP_HALF)), float(rng.uniform(-DROP_HALF, DROP_HALF)), height + 0.01]
            height += radius
            mass = float(np.clip(np.prod(mesh.extent) * 400.0, 0.05, 0.8))
            body = pb.createMultiBody(mass, shape, basePosition=pos, baseOrientation=q.tolist(), physicsClientId=cid)
            pb.changeDynamics(body, -1, lateralFriction=0.8, rollingFriction=0.001, spinningFriction=0.001,
                              linearDamping=0.05, angularDamping=0.05, physicsClientId=cid)
            bodies.append(body)
        for step in range(max_steps):
            pb.stepSimulation(physicsClientId=cid)
            if step > 240 and step % 60 == 0:
                speed = max(np.linalg.norm(pb.getBaseVelocity(b, physicsClientId=cid)[0]) for b in bodies)
                if speed < 2e-3:
                    break
        kept, poses = [], []
        for i, body in enumerate(bodies):
            pos, quat = pb.getBasePositionAndOrientation(body, physicsClientId=cid)
            pose = np.eye(4)
            pose[:3, :3] = _quat_to_matrix(quat)
            pose[:3, 3] = pos
            if np.hypot(pos[0], pos[1]) > KEEP_RADIUS or pos[2] < -0.01:
                continue
            zmin = float((meshes[i].vertices @ pose[:3, :3].T + pose[:3, 3])[:, 2].min())
            if zmin < 0:
                pose[2, 3] -= zmin
            kept.append(i)
            poses.append(pose)
    finally:
        pb.disconnect(physicsClientId=cid)
    return kept, np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
