"""Independent references for the env tests: MuJoCo C (mj_ray, mj_forward contacts) on the same MJCF."""
import mujoco
import numpy as np


def c_data(world, pose):
    """MjData with the car at pose (x, y, yaw), after mj_forward (so contacts are computed)."""
    d = mujoco.MjData(world.model)
    d.qpos[:3] = np.asarray(pose, np.float64)
    mujoco.mj_forward(world.model, d)
    return d


def c_crash(world, pose) -> bool:
    """MuJoCo C: does the chassis penetrate any geom at this pose?"""
    d = c_data(world, pose)
    return any(d.contact.dist[i] < 0 and world.chassis_geom in d.contact.geom[i] for i in range(d.ncon))


def c_touching(world, pose) -> list:
    """MuJoCo C: names of the geoms the chassis penetrates at this pose."""
    d = c_data(world, pose)
    m = world.model
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, int(g)) for i in range(d.ncon) if d.contact.dist[i] < 0
            for g in d.contact.geom[i] if g != world.chassis_geom]


def c_depth(world, origin, vecs):
    """mj_ray per ray (car body excluded): distances f64[...], inf where nothing is hit."""
    d = c_data(world, np.zeros(3))
    flat = np.asarray(vecs, np.float64).reshape(-1, 3)
    gid = np.zeros(1, np.int32)
    out = np.array([mujoco.mj_ray(world.model, d, np.asarray(origin, np.float64), v, None, 1, world.car_body, gid)
                    for v in flat])
    return np.where(out < 0, np.inf, out).reshape(np.shape(vecs)[:-1])
