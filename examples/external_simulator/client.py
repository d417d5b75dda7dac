#!/usr/bin/env python3
"""An external simulator for sacmrl, in Python: its own small vessel environment, trained by a
running sacmrl learner over gRPC (package ``sacmrl.v1``, ``proto/sacmrl/v1/sacmrl.proto``).

The loop, once per meta-rollout (PROTOCOL.md describes every call and field):

1. ``Scheduler.Lease`` a task (id, scenario TOML, z, K episodes, importance weight);
2. run its K episodes in this file's environment, calling ``Learner.Act`` every decision step
   with the newest policy (RL²: the recurrent state ``h`` and the previous action, reward and
   done flag carry across the K episodes; a task starts from h = 0, prev_action = -1);
3. ``Learner.PushTrajectories``: a header, then the steps cut into chunks of ``chunk_steps``;
4. ``Scheduler.Report`` the meta-return; ``Learner.Heartbeat`` (transport "external").

The environment (``PointMassEnv``) is deliberately not sacmrl's simulator: a constant-speed
point mass whose heading changes at a rate proportional to the rudder command, one crossing
target ship on a constant course, a goal and a rectangular area. It takes the area, the first
policy vessel (start, heading, speed, goal) and the first other vessel (the target) from the
task's scenario TOML when it has them, and otherwise draws a crossing encounter seeded by the
task id. Its observation (``OBS_FEATURES``) is computed here, in the layout of sacmrl's feature
table (so the network sees the same meaning at each index), zero padded to the learner's obs_dim.

Security: the calls go over TLS (``grpc.ssl_channel_credentials`` with the cluster's CA,
``--tls-ca`` or ``SACMRL_TLS_CA``) and carry the worker token as ``authorization: Bearer``
metadata (``--token-file`` or ``SACMRL_TOKEN_FILE``, or the token itself in ``SACMRL_TOKEN``;
never on the command line). ``--insecure`` (plaintext, no token) works only against loopback
servers started with ``--insecure``.

Requires grpcio, grpcio-tools and numpy (``scripts/setup.sh`` installs them into ``.venv``).
Generated stubs go to ``_gen/<digest>/`` next to this file (see gen_stubs.sh); never committed.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import ipaddress
import json
import math
import os
import shutil
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
REPO = HERE.parent.parent
PROTO_ROOT = REPO / "proto"
PROTO_FILE = PROTO_ROOT / "sacmrl" / "v1" / "sacmrl.proto"
GEN_ROOT = HERE / "_gen"

DEFAULT_SCHEDULER = "127.0.0.1:50051"
DEFAULT_LEARNER = "127.0.0.1:50052"

# ---------------------------------------------------------------------------------------------
# Stubs
# ---------------------------------------------------------------------------------------------


def stub_dir(proto_file: Path = PROTO_FILE, gen_root: Path = GEN_ROOT) -> Path:
    """The folder of the stubs of ``proto_file``: named by its SHA-256, as gen_stubs.sh does."""
    digest = hashlib.sha256(proto_file.read_bytes()).hexdigest()[:16]
    return gen_root / digest


def ensure_stubs(proto_file: Path = PROTO_FILE, gen_root: Path = GEN_ROOT) -> Path:
    """Generates the stubs with grpc_tools.protoc unless they exist; returns their folder.

    They are written to a temporary folder first and renamed into place, so a concurrent run
    never imports half-written files.
    """
    out = stub_dir(proto_file, gen_root)
    if (out / "sacmrl" / "v1" / "sacmrl_pb2_grpc.py").is_file():
        return out
    from grpc_tools import protoc  # only needed the first time

    gen_root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp.", dir=gen_root))
    try:
        include = str(Path(protoc.__file__).parent / "_proto")  # google/protobuf/*.proto
        rc = protoc.main(
            [
                "grpc_tools.protoc",
                f"-I{proto_file.parent.parent.parent}",
                f"-I{include}",
                f"--python_out={tmp}",
                f"--grpc_python_out={tmp}",
                str(proto_file),
            ]
        )
        if rc != 0:
            raise RuntimeError(f"grpc_tools.protoc exited {rc} on {proto_file}")
        try:
            os.rename(tmp, out)
        except OSError:
            if not out.is_dir():  # not "another run made it first"
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def load_stubs():
    """Imports (generating first if needed) the ``sacmrl.v1`` messages and service stubs."""
    path = str(ensure_stubs())
    if path not in sys.path:
        sys.path.insert(0, path)
    from sacmrl.v1 import sacmrl_pb2, sacmrl_pb2_grpc  # noqa: E402  (generated)

    return sacmrl_pb2, sacmrl_pb2_grpc


# ---------------------------------------------------------------------------------------------
# Tensors: packed little-endian, row-major, with their shape
# ---------------------------------------------------------------------------------------------

F32 = np.dtype("<f4")
I64 = np.dtype("<i8")


def tensor(pb, array: np.ndarray):
    """A ``sacmrl.v1.Tensor`` of an f32 or i64 array (converted to little-endian, C order)."""
    a = np.asarray(array)
    if a.dtype.kind == "f":
        dtype, a = pb.DTYPE_F32, np.ascontiguousarray(a, dtype=F32)
    elif a.dtype.kind in "iu":
        dtype, a = pb.DTYPE_I64, np.ascontiguousarray(a, dtype=I64)
    else:
        raise TypeError(f"tensor dtype {a.dtype} is neither float nor integer")
    return pb.Tensor(dtype=dtype, shape=list(a.shape), data=a.tobytes())


def array(pb, t, name: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """The array of a ``Tensor``; checks dtype, the element count and (if given) the shape."""
    if t is None:
        raise ValueError(f"tensor {name} is missing")
    if t.dtype == pb.DTYPE_F32:
        dt = F32
    elif t.dtype == pb.DTYPE_I64:
        dt = I64
    else:
        raise ValueError(f"tensor {name} has dtype {t.dtype}, neither F32 nor I64 (missing?)")
    got = tuple(int(s) for s in t.shape)
    if shape is not None and got != tuple(shape):
        raise ValueError(f"tensor {name} has shape {list(got)}, expected {list(shape)}")
    n = math.prod(got)
    if len(t.data) != n * dt.itemsize:
        raise ValueError(f"tensor {name} has {len(t.data)} bytes for shape {list(got)}")
    return np.frombuffer(t.data, dtype=dt).reshape(got)


# ---------------------------------------------------------------------------------------------
# The environment
# ---------------------------------------------------------------------------------------------

N_ACTIONS = 5
#: The five rudder commands of action indices 0..4, degrees; negative = port.
RUDDER_DEG = (-35.0, -15.0, 0.0, 15.0, 35.0)
#: Yaw rate per degree of rudder (deg/s per deg): 35 deg of rudder turns at 1.2 deg/s.
TURN_RATE_PER_RUDDER = 1.2 / 35.0
#: Service speeds of sacmrl's built-in vessel types (used when a scenario vessel has none).
SERVICE_SPEED_MPS = {"coastal": 6.17, "mariner": 7.72, "container": 7.0, "frigate": 9.0}

NEAR_MISS_M = 500.0

#: The observation of the agent, index by index. It follows the layout of sacmrl's own feature
#: table (crates/sacmrl-sim/src/obs.rs), so a policy that also trains on sacmrl's simulator
#: sees the same meaning at the same index; everything past the first vessel entry (more
#: vessels, obstacles) is zero (mask 0): this world has one target ship and no obstacles.
#: Own frame: "ahead" along the heading, "starboard" 90 deg clockwise of it. D, S, T and the
#: clip come from the run config's ``[env.observation]`` (defaults 1000 m, 10 m/s, 600 s, 5).
OBS_FEATURES = (
    "sin(heading)",
    "cos(heading)",
    "rudder command / 35 deg",
    "x in area ((x - centre) / half width)",
    "y in area ((y - centre) / half height)",
    "goal ahead / D",
    "goal starboard / D",
    "goal distance / D",
    "yaw rate / its maximum (1.2 deg/s)",
    "east edge distance / D, at most 1",
    "west edge distance / D, at most 1",
    "north edge distance / D, at most 1",
    "south edge distance / D, at most 1",
    "target mask (1 when the target is within sensor range)",
    "target ahead / D",
    "target starboard / D",
    "target relative velocity ahead / S",
    "target relative velocity starboard / S",
    "target distance / D",
    "DCPA / D",
    "TCPA / T, clamped to [-1, 1]",
)
#: Index of the first (and only) vessel entry: after 9 own and 4 boundary features.
VESSEL_ENTRY = 13


@dataclasses.dataclass(frozen=True)
class ObsConfig:
    """The scaling of the observation (the run config's ``[env.observation]``)."""

    nearest_vessels: int = 3
    sensor_range_m: float = 4000.0
    distance_scale_m: float = 1000.0
    speed_scale_mps: float = 10.0
    time_scale_s: float = 600.0
    clip: float = 5.0

    @staticmethod
    def from_table(t: dict) -> "ObsConfig":
        d = ObsConfig()
        return ObsConfig(**{f.name: type(getattr(d, f.name))(t.get(f.name, getattr(d, f.name)))
                            for f in dataclasses.fields(ObsConfig)})


#: Outcome names (``sacmrl.v1.Outcome`` without the prefix).
GOAL, VESSEL_COLLISION, OUT_OF_AREA, TIMEOUT = "GOAL", "VESSEL_COLLISION", "OUT_OF_AREA", "TIMEOUT"


@dataclasses.dataclass
class Ship:
    """A vessel of the point-mass world: position (m, x east, y north), compass heading (deg,
    0 = north, clockwise), speed (m/s)."""

    name: str
    x_m: float
    y_m: float
    heading_deg: float
    speed_mps: float

    def velocity(self) -> tuple[float, float]:
        h = math.radians(self.heading_deg)
        return self.speed_mps * math.sin(h), self.speed_mps * math.cos(h)


@dataclasses.dataclass
class Setup:
    """One scenario of the point-mass world (what an episode resets to)."""

    name: str
    area: tuple[float, float, float, float]  # x_min_m, x_max_m, y_min_m, y_max_m
    own: Ship
    goal: tuple[float, float]
    goal_radius_m: float
    target: Ship | None
    max_steps: int


def wrap_deg(a: float) -> float:
    """An angle in degrees wrapped to [0, 360) (``%`` alone can give 360.0 for -1e-15)."""
    a %= 360.0
    return 0.0 if a >= 360.0 else a


def own_frame(dx: float, dy: float, heading_deg: float) -> tuple[float, float]:
    """A world vector (east, north) in the own frame: (ahead, starboard)."""
    h = math.radians(heading_deg)
    return dx * math.sin(h) + dy * math.cos(h), dx * math.cos(h) - dy * math.sin(h)


def cpa(px: float, py: float, wx: float, wy: float) -> tuple[float, float]:
    """(DCPA m, TCPA s) of a target at relative position p moving at relative velocity w, as
    sacmrl computes them: TCPA is negative once the closest point is past, and DCPA is the
    distance at that (past) time."""
    w2 = wx * wx + wy * wy
    tcpa = -(px * wx + py * wy) / w2 if w2 > 1e-12 else 0.0
    return math.hypot(px + wx * tcpa, py + wy * tcpa), tcpa


def segment_min_distance(px: float, py: float, wx: float, wy: float, dt: float) -> float:
    """Smallest |p + w t| for t in [0, dt]: the closest approach within one sub-step."""
    w2 = wx * wx + wy * wy
    t = 0.0 if w2 < 1e-12 else min(max(-(px * wx + py * wy) / w2, 0.0), dt)
    return math.hypot(px + wx * t, py + wy * t)


def setup_from_task(
    scenario_toml: str,
    task_id: int,
    seed: int,
    max_steps: int,
    time_step_s: float,
) -> Setup:
    """The point-mass scenario of a task: from its scenario TOML (area, first policy vessel,
    first other vessel) when it parses, else a crossing encounter drawn from (seed, task id)."""
    try:
        sc = tomllib.loads(scenario_toml)
        a = sc["area"]
        area = (float(a["x_min_m"]), float(a["x_max_m"]), float(a["y_min_m"]), float(a["y_max_m"]))
        vessels = sc["vessels"]
        own_spec = next(v for v in vessels if v.get("controller", "policy") == "policy")
        others = [v for v in vessels if v is not own_spec]

        def ship(v) -> Ship:
            speed = v.get("speed_mps", SERVICE_SPEED_MPS.get(v.get("type", "coastal"), 6.0))
            return Ship(v["name"], float(v["x_m"]), float(v["y_m"]), float(v["heading_deg"]),
                        float(speed))

        steps = max_steps
        if "max_duration_s" in sc:
            steps = min(steps, max(1, int(float(sc["max_duration_s"]) / time_step_s)))
        return Setup(
            name=str(sc.get("name", f"task-{task_id}")),
            area=area,
            own=ship(own_spec),
            goal=(float(own_spec["goal_x_m"]), float(own_spec["goal_y_m"])),
            goal_radius_m=float(own_spec.get("goal_radius_m", 150.0)),
            target=ship(others[0]) if others else None,
            max_steps=steps,
        )
    except (tomllib.TOMLDecodeError, KeyError, TypeError, ValueError, StopIteration):
        return random_setup(task_id, seed, max_steps)


def random_setup(task_id: int, seed: int, max_steps: int) -> Setup:
    """A crossing encounter seeded by (seed, task id): the own ship heads north to a goal 3 km
    ahead; the target comes from starboard on a course that meets it near the middle."""
    rng = np.random.default_rng([seed, task_id])
    speed = 6.0
    own = Ship("own", 4000.0, 1000.0, 0.0, speed)
    meet_y = 1000.0 + speed * float(rng.uniform(200.0, 300.0))
    t_meet = (meet_y - own.y_m) / speed
    course = float(rng.uniform(240.0, 300.0))  # from starboard, heading roughly west
    tspeed = float(rng.uniform(4.0, 8.0))
    vx, vy = tspeed * math.sin(math.radians(course)), tspeed * math.cos(math.radians(course))
    target = Ship("target", own.x_m - vx * t_meet, meet_y - vy * t_meet, course, tspeed)
    return Setup(f"crossing-{task_id}", (0.0, 8000.0, 0.0, 8000.0), own, (4000.0, 4000.0),
                 150.0, target, max_steps)


class PointMassEnv:
    """The point-mass world of one scenario. Rewards, per decision step of ``time_step_s``:
    progress toward the goal (m / 100), -0.01 per step, -0.1 × (1 - d / 500 m) while the target
    is nearer than 500 m; +10 at the goal, -10 for a collision (separation under
    ``safety_distance_m`` at any time within the step), -5 for leaving the area."""

    SUBSTEPS = 5

    def __init__(self, setup: Setup, time_step_s: float, safety_distance_m: float,
                 obs: ObsConfig = ObsConfig()):
        self.setup = setup
        self.obs = obs
        self.dt = time_step_s
        self.safety_m = safety_distance_m
        self.reset()

    def reset(self) -> None:
        """Back to the scenario's start (each of a task's K episodes starts here)."""
        self.own = dataclasses.replace(self.setup.own)
        self.target = dataclasses.replace(self.setup.target) if self.setup.target else None
        self.rudder_deg = 0.0
        self.steps = 0
        self.episode_return = 0.0
        self.min_separation_m = math.inf
        self.path_length_m = 0.0
        self.outcome: str | None = None
        self.collided_with = ""
        if self.target:
            self.min_separation_m = self._separation()

    def _separation(self) -> float:
        return math.hypot(self.target.x_m - self.own.x_m, self.target.y_m - self.own.y_m)

    def goal_distance_m(self) -> float:
        return math.hypot(self.setup.goal[0] - self.own.x_m, self.setup.goal[1] - self.own.y_m)

    def observe(self, obs_dim: int) -> np.ndarray:
        """The observation (``OBS_FEATURES``), clipped, zero padded to ``obs_dim``."""
        if obs_dim < len(OBS_FEATURES):
            raise ValueError(f"obs_dim {obs_dim} is under this simulator's {len(OBS_FEATURES)}")
        oc, o, s = self.obs, self.own, self.setup
        inv_d, inv_s = 1.0 / oc.distance_scale_m, 1.0 / oc.speed_scale_mps
        f = np.zeros(obs_dim, dtype=np.float64)
        h = math.radians(o.heading_deg)
        f[0], f[1] = math.sin(h), math.cos(h)
        f[2] = self.rudder_deg / 35.0
        x0, x1, y0, y1 = s.area
        f[3] = (o.x_m - 0.5 * (x0 + x1)) * 2.0 / (x1 - x0)
        f[4] = (o.y_m - 0.5 * (y0 + y1)) * 2.0 / (y1 - y0)
        gx, gy = s.goal[0] - o.x_m, s.goal[1] - o.y_m
        ga, gs = own_frame(gx, gy, o.heading_deg)
        f[5], f[6], f[7] = ga * inv_d, gs * inv_d, math.hypot(gx, gy) * inv_d
        f[8] = self.rudder_deg / 35.0  # the yaw rate follows the rudder at once here
        f[9:13] = np.clip(np.array([x1 - o.x_m, o.x_m - x0, y1 - o.y_m, o.y_m - y0]) * inv_d,
                          0.0, 1.0)
        if self.target and oc.nearest_vessels >= 1:
            t = self.target
            px, py = t.x_m - o.x_m, t.y_m - o.y_m
            dist = math.hypot(px, py)
            if dist <= oc.sensor_range_m:
                (ovx, ovy), (tvx, tvy) = o.velocity(), t.velocity()
                wx, wy = tvx - ovx, tvy - ovy
                pa, ps = own_frame(px, py, o.heading_deg)
                wa, ws = own_frame(wx, wy, o.heading_deg)
                dcpa, tcpa = cpa(px, py, wx, wy)
                e = VESSEL_ENTRY
                f[e:e + 7] = (1.0, pa * inv_d, ps * inv_d, wa * inv_s, ws * inv_s, dist * inv_d,
                              dcpa * inv_d)
                f[e + 7] = min(max(tcpa / oc.time_scale_s, -1.0), 1.0)
        return np.clip(f, -oc.clip, oc.clip).astype(np.float32)

    def step(self, action: int) -> tuple[float, bool]:
        """Applies rudder command ``action`` (0..4) for one decision step: (reward, done)."""
        if not 0 <= action < N_ACTIONS:
            raise ValueError(f"action {action} is outside 0..{N_ACTIONS - 1}")
        if self.outcome is not None:
            raise RuntimeError("step after the episode ended: reset first")
        before = self.goal_distance_m()
        self.rudder_deg = RUDDER_DEG[action]
        yaw_rate_deg_s = self.rudder_deg * TURN_RATE_PER_RUDDER
        h = self.dt / self.SUBSTEPS
        collided = False
        for _ in range(self.SUBSTEPS):
            ox, oy = self.own.velocity()
            if self.target:
                tx, ty = self.target.velocity()
                px, py = self.target.x_m - self.own.x_m, self.target.y_m - self.own.y_m
                d = segment_min_distance(px, py, tx - ox, ty - oy, h)
                self.min_separation_m = min(self.min_separation_m, d)
                collided |= d < self.safety_m
                self.target.x_m += tx * h
                self.target.y_m += ty * h
            self.own.x_m += ox * h
            self.own.y_m += oy * h
            self.own.heading_deg = wrap_deg(self.own.heading_deg + yaw_rate_deg_s * h)
            self.path_length_m += self.own.speed_mps * h
        self.steps += 1
        after = self.goal_distance_m()
        reward = (before - after) / 100.0 - 0.01
        if self.target:
            sep = self._separation()
            if sep < NEAR_MISS_M:
                reward -= 0.1 * (1.0 - sep / NEAR_MISS_M)
        x0, x1, y0, y1 = self.setup.area
        if collided:
            self.outcome, self.collided_with = VESSEL_COLLISION, self.target.name
            reward -= 10.0
        elif not (x0 <= self.own.x_m <= x1 and y0 <= self.own.y_m <= y1):
            self.outcome = OUT_OF_AREA
            reward -= 5.0
        elif after <= self.setup.goal_radius_m:
            self.outcome = GOAL
            reward += 10.0
        elif self.steps >= self.setup.max_steps:
            self.outcome = TIMEOUT
        self.episode_return += reward
        return reward, self.outcome is not None


# ---------------------------------------------------------------------------------------------
# Meta-rollouts
# ---------------------------------------------------------------------------------------------


@dataclasses.dataclass
class RunConfig:
    """What the client takes from ``Scheduler.GetRunConfig``."""

    max_vessels: int
    obs_dim: int
    chunk_steps: int
    time_step_s: float
    max_steps: int
    safety_distance_m: float
    observation: ObsConfig = ObsConfig()

    @staticmethod
    def from_proto(rc) -> "RunConfig":
        worker = tomllib.loads(rc.worker_toml) if rc.worker_toml else {}
        env = tomllib.loads(rc.env_toml) if rc.env_toml else {}
        return RunConfig(
            max_vessels=int(rc.max_vessels),
            obs_dim=int(rc.obs_dim),
            chunk_steps=int(worker.get("chunk_steps", 32)),
            time_step_s=float(env.get("time_step_s", 5.0)),
            max_steps=int(env.get("max_steps", 400)),
            safety_distance_m=float(env.get("collision", {}).get("safety_distance_m", 150.0)),
            observation=ObsConfig.from_table(env.get("observation", {})),
        )


class Recording:
    """The steps of one meta-rollout, all ``V`` slots, step-major (what the chunks are cut from).
    Slot 0 is the agent; the other slots never act (active 0, obs 0, action 0, log-prob 0)."""

    def __init__(self, n_vessels: int, obs_dim: int):
        self.v, self.o = n_vessels, obs_dim
        self.h_before: list[np.ndarray | None] = []  # [V,H] before each step (None: zeros)
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in (
            "obs", "prev_action", "prev_reward", "prev_done", "active", "action",
            "behaviour_log_prob", "behaviour_value", "reward", "done")}
        self.versions: list[int] = []

    @property
    def steps(self) -> int:
        return len(self.versions)

    def add(self, h_before, version: int, **rows: np.ndarray) -> None:
        """One decision step: the state before it and every per-slot row of it."""
        assert rows.keys() == self.rows.keys(), sorted(rows)
        self.h_before.append(None if h_before is None else h_before.copy())
        for k, r in rows.items():
            self.rows[k].append(np.array(r, copy=True))
        self.versions.append(int(version))

    def chunks(self, pb, task_id: int, chunk_steps: int, hidden: int) -> list:
        """The ``TrajectoryChunk`` messages: consecutive runs of ``chunk_steps`` steps (the last
        may be shorter), ``h0`` the recurrent state before each chunk's first step, and
        ``policy_version`` the oldest version that acted in the chunk."""
        out = []
        v = self.v
        for index, start in enumerate(range(0, self.steps, chunk_steps)):
            end = min(start + chunk_steps, self.steps)
            s = end - start
            h0 = self.h_before[start]
            h0 = np.zeros((v, hidden), np.float32) if h0 is None else h0

            def rows(k, dtype):
                return np.stack(self.rows[k][start:end]).astype(dtype)

            out.append(pb.TrajectoryChunk(
                task_id=task_id,
                chunk_index=index,
                policy_version=min(self.versions[start:end]),
                steps=s,
                n_vessels=v,
                obs_dim=self.o,
                hidden=hidden,
                h0=tensor(pb, h0.astype(np.float32)),
                obs=tensor(pb, rows("obs", np.float32)),
                prev_action=tensor(pb, rows("prev_action", np.int64)),
                prev_reward=tensor(pb, rows("prev_reward", np.float32)),
                prev_done=tensor(pb, rows("prev_done", np.float32)),
                comm_mask=tensor(pb, np.zeros((s, v, v), np.float32)),
                active=tensor(pb, rows("active", np.float32)),
                action=tensor(pb, rows("action", np.int64)),
                behaviour_log_prob=tensor(pb, rows("behaviour_log_prob", np.float32)),
                behaviour_value=tensor(pb, rows("behaviour_value", np.float32)),
                reward=tensor(pb, rows("reward", np.float32)),
                done=tensor(pb, rows("done", np.float32)),
            ))
        return out


@dataclasses.dataclass
class MetaRollout:
    """A finished meta-rollout, ready to push (header + chunks) and report."""

    header: object
    chunks: list
    episodes: list
    meta_return: float
    outcomes: list[str]
    versions: tuple[int, int]


def act_seed(seed: int, task_id: int, step: int) -> int:
    """The seed of one ``Act`` draw: distinct per (seed, task, step), reproducible."""
    d = hashlib.blake2b(f"{seed}/{task_id}/{step}".encode(), digest_size=8).digest()
    return int.from_bytes(d, "little")


def run_meta_rollout(pb, act, task, cfg: RunConfig, seed: int, worker_id: str,
                     heartbeat=lambda: None) -> MetaRollout:
    """Runs the task's K episodes with ``act`` (``Learner.Act``) choosing the agent's rudder.

    RL²: the recurrent state ``h`` and the previous action/reward/done carry across the K
    episodes; the task starts with ``h`` absent (zeros), prev_action -1, prev_reward 0 and
    prev_done 0. Only acting slots take ``h_next``; the others keep their state (zeros here).
    """
    v, o = cfg.max_vessels, cfg.obs_dim
    setup = setup_from_task(task.scenario_toml, task.task_id, seed, cfg.max_steps,
                            cfg.time_step_s)
    env = PointMassEnv(setup, cfg.time_step_s, cfg.safety_distance_m, cfg.observation)
    rec = Recording(v, o)
    h: np.ndarray | None = None  # [V,H] once the first Act reply told us H
    prev_action = np.full(v, -1, np.int64)
    prev_reward = np.zeros(v, np.float32)
    prev_done = np.zeros(v, np.float32)
    active = np.zeros(v, np.float32)
    active[0] = 1.0
    episodes, outcomes = [], []
    meta_return = 0.0
    for _ in range(max(task.episodes, 1)):
        env.reset()
        done = False
        while not done:
            obs = np.zeros((v, o), np.float32)
            obs[0] = env.observe(o)
            req = pb.ActRequest(
                policy_version=0,  # the newest
                n_envs=1,
                n_vessels=v,
                obs=tensor(pb, obs[None]),
                prev_action=tensor(pb, prev_action[None]),
                prev_reward=tensor(pb, prev_reward[None]),
                prev_done=tensor(pb, prev_done[None]),
                seed=act_seed(seed, task.task_id, rec.steps),
            )
            if h is not None:
                req.h.CopyFrom(tensor(pb, h[None]))
            reply = act(req)
            a = array(pb, reply.action, "action", (1, v))[0]
            lp = array(pb, reply.log_prob, "log_prob", (1, v))[0]
            val = array(pb, reply.value, "value", (1, v))[0]
            h_next = array(pb, reply.h_next, "h_next")
            if h_next.ndim != 3 or h_next.shape[:2] != (1, v):
                raise ValueError(f"h_next has shape {list(h_next.shape)}, expected [1,{v},H]")
            action = int(a[0])
            if not 0 <= action < N_ACTIONS:
                raise ValueError(f"Act answered action {action}, outside 0..4")
            h_before = h
            if h is None:
                h = np.zeros((v, h_next.shape[2]), np.float32)
            reward, done = env.step(action)
            actions = np.zeros(v, np.int64)
            actions[0] = action
            log_probs = np.zeros(v, np.float32)
            log_probs[0] = lp[0]
            rewards = np.zeros(v, np.float32)
            rewards[0] = reward
            dones = np.zeros(v, np.float32)
            dones[0] = 1.0 if done else 0.0
            rec.add(h_before, reply.policy_version, obs=obs, prev_action=prev_action,
                    prev_reward=prev_reward, prev_done=prev_done, active=active, action=actions,
                    behaviour_log_prob=log_probs, behaviour_value=val, reward=rewards,
                    done=dones)
            h[0] = h_next[0, 0]  # the acting slot advances; the others keep their state
            prev_action[0], prev_reward[0], prev_done[0] = action, reward, dones[0]
            heartbeat()
        outcomes.append(env.outcome)
        meta_return += env.episode_return
        vessels = [pb.VesselOutcome(
            name=setup.own.name, is_agent=True, controller="policy",
            outcome=pb.Outcome.Value("OUTCOME_" + env.outcome),
            collided_with=env.collided_with,
            min_separation_m=env.min_separation_m,  # +inf when alone, as sacmrl says it
            episode_return=env.episode_return, steps=env.steps,
            path_length_m=env.path_length_m)]
        if setup.target:
            # The target keeps its course to the episode's end (it cannot reach a goal here).
            t = setup.target
            vessels.append(pb.VesselOutcome(
                name=t.name, is_agent=False, controller="keep-course",
                outcome=pb.Outcome.Value(
                    "OUTCOME_VESSEL_COLLISION" if env.outcome == VESSEL_COLLISION
                    else "OUTCOME_TIMEOUT"),
                collided_with=setup.own.name if env.outcome == VESSEL_COLLISION else "",
                min_separation_m=env.min_separation_m, episode_return=0.0, steps=env.steps,
                path_length_m=t.speed_mps * cfg.time_step_s * env.steps))
        episodes.append(pb.EpisodeOutcome(scenario=setup.name, steps=env.steps,
                                          duration_s=env.steps * cfg.time_step_s,
                                          vessels=vessels))
    hidden = h.shape[1]
    chunks = rec.chunks(pb, task.task_id, cfg.chunk_steps, hidden)
    n_ships = 2 if setup.target else 1
    header = pb.MetaRolloutHeader(
        task_id=task.task_id,
        importance_weight=task.importance_weight,
        z=list(task.z),
        from_nominal=task.from_nominal,
        meta_return=meta_return,
        episodes=episodes,
        agent_steps=rec.steps,
        vessel_steps=rec.steps * n_ships,
        newest_policy_version=max(rec.versions),
        n_chunks=len(chunks),
        worker_id=worker_id,
        sent_unix_ns=time.time_ns(),
    )
    return MetaRollout(header, chunks, episodes, meta_return, outcomes,
                       (min(rec.versions), max(rec.versions)))


def messages(pb, m: MetaRollout):
    """The ``PushTrajectories`` stream of one meta-rollout: the header, then its chunks in
    order."""
    yield pb.TrajectoryMessage(header=m.header)
    for c in m.chunks:
        yield pb.TrajectoryMessage(chunk=c)


# ---------------------------------------------------------------------------------------------
# The program
# ---------------------------------------------------------------------------------------------


class Fatal(Exception):
    """A gRPC error the client does not go on after."""


def is_loopback(addr: str) -> bool:
    """Whether ``addr`` ("host:port", "[::1]:port") names a loopback host."""
    host = addr.rsplit(":", 1)[0].strip("[]") if ":" in addr else addr
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_channels(grpc, args, opts):
    """The scheduler's and the learner's channels: TLS with the CA and the bearer token, or
    plaintext with ``--insecure`` (loopback only)."""
    if args.insecure:
        for addr in (args.scheduler, args.learner):
            if not is_loopback(addr):
                raise Fatal(f"--insecure is only allowed against loopback servers, not {addr}")
        return (grpc.insecure_channel(args.scheduler, options=opts),
                grpc.insecure_channel(args.learner, options=opts))
    if not args.tls_ca:
        raise Fatal("the servers speak TLS: give --tls-ca FILE (or SACMRL_TLS_CA), the "
                    "cluster's CA certificate; plaintext only with --insecure on loopback")
    with open(args.tls_ca, "rb") as f:
        ca = f.read()
    if args.token_file:
        with open(args.token_file, encoding="ascii") as f:
            token = f.read().strip()
    else:
        token = os.environ.get("SACMRL_TOKEN", "").strip()
    if not token:
        raise Fatal("the calls carry a bearer token: give --token-file FILE (or "
                    "SACMRL_TOKEN_FILE, or the token itself in SACMRL_TOKEN)")
    creds = grpc.composite_channel_credentials(
        grpc.ssl_channel_credentials(root_certificates=ca),
        grpc.access_token_call_credentials(token))
    if args.tls_domain:
        opts = opts + [("grpc.ssl_target_name_override", args.tls_domain)]
    return (grpc.secure_channel(args.scheduler, creds, options=opts),
            grpc.secure_channel(args.learner, creds, options=opts))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scheduler", default=DEFAULT_SCHEDULER, help="HOST:PORT (%(default)s)")
    p.add_argument("--learner", default=DEFAULT_LEARNER, help="HOST:PORT (%(default)s)")
    p.add_argument("--meta-rollouts", type=int, default=16,
                   help="meta-rollouts to run, then exit (%(default)s)")
    p.add_argument("--worker-id", default=f"python-{os.getpid()}",
                   help="this simulator's name at the learner and scheduler (%(default)s)")
    p.add_argument("--seed", type=int, default=1, help="seed of the draws (%(default)s)")
    p.add_argument("--connect-timeout-s", type=float, default=30.0,
                   help="how long to wait for both servers at start (%(default)s)")
    p.add_argument("--tls-ca", default=os.environ.get("SACMRL_TLS_CA") or None,
                   help="PEM CA certificate of the cluster (SACMRL_TLS_CA)")
    p.add_argument("--tls-domain", default=os.environ.get("SACMRL_TLS_DOMAIN") or None,
                   help="server name to check in the certificates (default: the host; "
                        "SACMRL_TLS_DOMAIN)")
    p.add_argument("--token-file", default=os.environ.get("SACMRL_TOKEN_FILE") or None,
                   help="file with the worker token (SACMRL_TOKEN_FILE; or SACMRL_TOKEN)")
    p.add_argument("--insecure", action="store_true",
                   default=os.environ.get("SACMRL_INSECURE", "").lower() in ("1", "true", "yes"),
                   help="plaintext without a token, loopback servers only (SACMRL_INSECURE)")
    args = p.parse_args(argv)
    if args.meta_rollouts < 1:
        p.error("--meta-rollouts must be at least 1")

    import grpc

    pb, pbg = load_stubs()
    opts = [("grpc.max_send_message_length", 16 << 20),
            ("grpc.max_receive_message_length", 16 << 20)]
    try:
        sch_ch, lrn_ch = open_channels(grpc, args, opts)
    except Fatal as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    for name, ch, addr in (("scheduler", sch_ch, args.scheduler),
                           ("learner", lrn_ch, args.learner)):
        try:
            grpc.channel_ready_future(ch).result(timeout=args.connect_timeout_s)
        except grpc.FutureTimeoutError:
            print(f"error: the {name} at {addr} did not answer within "
                  f"{args.connect_timeout_s} s", file=sys.stderr)
            return 1
    scheduler = pbg.SchedulerStub(sch_ch)
    learner = pbg.LearnerStub(lrn_ch)

    summary = {"worker_id": args.worker_id, "meta_rollouts": 0, "pushed": 0, "accepted": 0,
               "rejected": {}, "episodes": 0, "outcomes": {}, "first_policy_version": None,
               "last_policy_version": None, "learner_policy_version": None}
    vessel_steps = 0
    last_beat = [0.0]

    def call(what, fn, req, timeout_s=30.0):
        try:
            return fn(req, timeout=timeout_s)
        except grpc.RpcError as e:
            raise Fatal(f"{what}: {e.code().name}: {e.details()}") from None

    def beat(leaving=False, force=False):
        now = time.monotonic()
        if not (force or leaving or now - last_beat[0] >= 2.0):
            return
        last_beat[0] = now
        call("Learner.Heartbeat", learner.Heartbeat, pb.WorkerHeartbeat(
            worker_id=args.worker_id, transport="external",
            policy_version=summary["last_policy_version"] or 0,
            vessel_steps=vessel_steps, leaving=leaving))

    def act(req):
        return call("Learner.Act", learner.Act, req)

    try:
        rc = RunConfig.from_proto(call("Scheduler.GetRunConfig", scheduler.GetRunConfig,
                                       pb.GetRunConfigRequest()))
        if rc.obs_dim < len(OBS_FEATURES):
            raise Fatal(f"obs_dim {rc.obs_dim} is under this simulator's "
                        f"{len(OBS_FEATURES)} features")
        beat(force=True)
        for i in range(args.meta_rollouts):
            tasks = call("Scheduler.Lease", scheduler.Lease,
                         pb.LeaseRequest(worker_id=args.worker_id, max_tasks=1)).tasks
            if not tasks:
                raise Fatal("Scheduler.Lease: the reply holds no task")
            task = tasks[0]
            m = run_meta_rollout(pb, act, task, rc, args.seed, args.worker_id, beat)
            vessel_steps += m.header.vessel_steps
            summary["meta_rollouts"] += 1
            summary["episodes"] += len(m.episodes)
            for o in m.outcomes:
                summary["outcomes"][o.lower()] = summary["outcomes"].get(o.lower(), 0) + 1
            if summary["first_policy_version"] is None:
                summary["first_policy_version"] = m.versions[0]
            summary["last_policy_version"] = m.versions[1]
            summary["pushed"] += 1
            try:
                # A full ingest queue makes the learner wait (backpressure): allow for it.
                push = learner.PushTrajectories(messages(pb, m), timeout=300.0)
                verdict = f"accepted (learner v{push.policy_version})"
                summary["accepted"] += 1
                summary["learner_policy_version"] = push.policy_version
            except grpc.RpcError as e:
                if e.code() != grpc.StatusCode.FAILED_PRECONDITION:
                    raise Fatal(f"Learner.PushTrajectories: {e.code().name}: {e.details()}")
                # Stale (or from the future): the learner will not train on it. Drop it and go
                # on; the report below still scores the task for the sampler.
                name = e.code().name
                summary["rejected"][name] = summary["rejected"].get(name, 0) + 1
                verdict = f"dropped ({name}: {e.details()})"
            call("Scheduler.Report", scheduler.Report, pb.ReportRequest(
                task_id=task.task_id, meta_return=m.meta_return, worker_id=args.worker_id,
                policy_version=m.versions[1], episodes=m.episodes))
            beat(force=True)
            steps = m.header.agent_steps
            print(f"meta-rollout {i + 1}/{args.meta_rollouts}: task {task.task_id} "
                  f"K={len(m.episodes)} steps={steps} chunks={len(m.chunks)} "
                  f"return={m.meta_return:.3f} outcomes={','.join(o.lower() for o in m.outcomes)} "
                  f"policy v{m.versions[0]}..v{m.versions[1]} -> {verdict}", flush=True)
        beat(leaving=True)
    except Fatal as e:
        print(f"error: {e}", file=sys.stderr)
        print(json.dumps({**summary, "error": str(e)}), flush=True)
        return 1
    finally:
        sch_ch.close()
        lrn_ch.close()
    print(json.dumps(summary), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
