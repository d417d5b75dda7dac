"""Unit tests of the external simulator (client.py): tensor packing, the point-mass geometry
and dynamics, the meta-rollout and its chunks, and the gRPC loop against in-process fake
servers (so they run without a sacmrl build).

Run: .venv/bin/python -m unittest discover -s examples/external_simulator -v
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import struct
import sys
import threading
import unittest
from concurrent import futures
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import client  # noqa: E402

pb, pbg = client.load_stubs()

SCENARIO = """
name = "crossing-test"
max_duration_s = 100.0

[area]
x_min_m = 0.0
x_max_m = 8000.0
y_min_m = 0.0
y_max_m = 6000.0

[[vessels]]
name = "T"
controller = "keep-course"
x_m = 6000.0
y_m = 3000.0
heading_deg = 270.0
speed_mps = 5.0
goal_x_m = 0.0
goal_y_m = 3000.0

[[vessels]]
name = "A"
type = "mariner"
controller = "policy"
x_m = 4000.0
y_m = 1000.0
heading_deg = 0.0
goal_x_m = 4000.0
goal_y_m = 5000.0
goal_radius_m = 200.0
"""


def cfg(**kw) -> client.RunConfig:
    base = dict(max_vessels=3, obs_dim=24, chunk_steps=4, time_step_s=5.0, max_steps=10,
                safety_distance_m=150.0)
    base.update(kw)
    return client.RunConfig(**base)


class Task:
    """Stands in for a leased ``sacmrl.v1.Task``."""

    def __init__(self, task_id=7, episodes=2, scenario_toml=""):
        self.task_id = task_id
        self.episodes = episodes
        self.scenario_toml = scenario_toml
        self.importance_weight = 0.75
        self.z = [0.1, 0.9]
        self.from_nominal = True


class FakePolicy:
    """A deterministic stand-in for Learner.Act: action = call index mod 5, log-prob -1.5,
    value 0.25, h_next = h + 1 in every slot, policy version = 3 + call index // 5."""

    def __init__(self, hidden=6):
        self.hidden = hidden
        self.requests = []

    def __call__(self, req):
        self.requests.append(req)
        e, v = req.n_envs, req.n_vessels
        n = len(self.requests) - 1
        h = (client.array(pb, req.h, "h", (e, v, self.hidden)) if req.HasField("h")
             else np.zeros((e, v, self.hidden), np.float32))
        return pb.ActReply(
            policy_version=3 + n // 5,
            action=client.tensor(pb, np.full((e, v), n % 5, np.int64)),
            log_prob=client.tensor(pb, np.full((e, v), -1.5, np.float32)),
            value=client.tensor(pb, np.full((e, v), 0.25, np.float32)),
            logits=client.tensor(pb, np.zeros((e, v, 5), np.float32)),
            h_next=client.tensor(pb, h + 1.0),
        )


def angle_diff(a: float, b: float) -> float:
    """a - b in degrees, wrapped to [-180, 180)."""
    return (a - b + 180.0) % 360.0 - 180.0


def chunk_arrays(c):
    s, v, o, h = c.steps, c.n_vessels, c.obs_dim, c.hidden
    shapes = {"h0": (v, h), "obs": (s, v, o), "comm_mask": (s, v, v)}
    out = {}
    for name in ("h0", "obs", "prev_action", "prev_reward", "prev_done", "comm_mask", "active",
                 "action", "behaviour_log_prob", "behaviour_value", "reward", "done"):
        out[name] = client.array(pb, getattr(c, name), name, shapes.get(name, (s, v)))
    return out


class TensorTest(unittest.TestCase):
    def test_f32_is_packed_little_endian_row_major(self):
        t = client.tensor(pb, np.array([[1.0, -2.0, 0.5]], np.float64))
        self.assertEqual(t.dtype, pb.DTYPE_F32)
        self.assertEqual(list(t.shape), [1, 3])
        self.assertEqual(t.data, struct.pack("<3f", 1.0, -2.0, 0.5))

    def test_i64_is_packed_little_endian(self):
        t = client.tensor(pb, np.array([[-1, 4], [2, 0]], np.int32))
        self.assertEqual(t.dtype, pb.DTYPE_I64)
        self.assertEqual(t.data, struct.pack("<4q", -1, 4, 2, 0))

    def test_round_trip_and_shape_checks(self):
        a = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
        t = client.tensor(pb, a)
        np.testing.assert_array_equal(client.array(pb, t, "a", (2, 3, 4)), a)
        with self.assertRaisesRegex(ValueError, "shape"):
            client.array(pb, t, "a", (2, 4, 3))
        t.data = t.data[:-4]
        with self.assertRaisesRegex(ValueError, "bytes"):
            client.array(pb, t, "a")
        with self.assertRaisesRegex(ValueError, "dtype"):
            client.array(pb, pb.Tensor(), "empty")


class GeometryTest(unittest.TestCase):
    def test_own_frame_is_ahead_and_starboard(self):
        for heading, world, expected in [
            (0.0, (0.0, 1.0), (1.0, 0.0)),    # north-bound: north is ahead
            (0.0, (1.0, 0.0), (0.0, 1.0)),    # ... and east is starboard
            (90.0, (1.0, 0.0), (1.0, 0.0)),   # east-bound: east is ahead
            (90.0, (0.0, -1.0), (0.0, 1.0)),  # ... and south is starboard
            (180.0, (1.0, 0.0), (0.0, -1.0)),  # south-bound: east is port
        ]:
            got = client.own_frame(*world, heading)
            self.assertAlmostEqual(got[0], expected[0], places=12, msg=(heading, world))
            self.assertAlmostEqual(got[1], expected[1], places=12, msg=(heading, world))

    def test_cpa(self):
        # Head-on at 10 m/s closing from 1000 m: collision in 100 s.
        self.assertEqual(client.cpa(0.0, 1000.0, 0.0, -10.0), (0.0, 100.0))
        # Offset by 100 m: passes at 100 m.
        d, t = client.cpa(100.0, 1000.0, 0.0, -10.0)
        self.assertAlmostEqual(d, 100.0)
        self.assertAlmostEqual(t, 100.0)
        # Opening: the closest point is past (TCPA negative), DCPA taken at that time (as sacmrl).
        d, t = client.cpa(50.0, 1000.0, 0.0, 10.0)
        self.assertAlmostEqual(d, 50.0)
        self.assertAlmostEqual(t, -100.0)

    def test_closest_approach_within_a_step_does_not_tunnel(self):
        # Both ends 100 m apart, but the target passes through the own ship mid-step.
        self.assertEqual(client.segment_min_distance(0.0, 100.0, 0.0, -40.0, 5.0), 0.0)
        self.assertAlmostEqual(client.segment_min_distance(30.0, 100.0, 0.0, -40.0, 5.0), 30.0)
        # Not reached within the step: the end of the step is the closest.
        self.assertAlmostEqual(client.segment_min_distance(0.0, 300.0, 0.0, -40.0, 5.0), 100.0)


class EnvTest(unittest.TestCase):
    def test_setup_reads_the_first_policy_vessel_and_the_target(self):
        s = client.setup_from_task(SCENARIO, 1, 1, max_steps=400, time_step_s=5.0)
        self.assertEqual(s.name, "crossing-test")
        self.assertEqual(s.area, (0.0, 8000.0, 0.0, 6000.0))
        self.assertEqual((s.own.name, s.own.x_m, s.own.y_m, s.own.heading_deg),
                         ("A", 4000.0, 1000.0, 0.0))
        self.assertEqual(s.own.speed_mps, 7.72)  # the mariner's service speed
        self.assertEqual((s.goal, s.goal_radius_m), ((4000.0, 5000.0), 200.0))
        self.assertEqual((s.target.name, s.target.heading_deg, s.target.speed_mps),
                         ("T", 270.0, 5.0))
        self.assertEqual(s.max_steps, 20)  # max_duration_s 100 / 5 s

    def test_unparsable_scenario_gives_a_seeded_crossing(self):
        a = client.setup_from_task("not = [toml", 5, 1, 50, 5.0)
        b = client.setup_from_task("", 5, 1, 50, 5.0)
        c = client.setup_from_task("", 6, 1, 50, 5.0)
        self.assertEqual(a, b)
        self.assertNotEqual(a.target, c.target)
        self.assertEqual(a.max_steps, 50)
        # The target comes from starboard (east of a north-bound own ship).
        self.assertGreater(a.target.x_m, a.own.x_m)

    def test_rudder_turns_to_starboard_and_straight_keeps_course(self):
        s = client.setup_from_task(SCENARIO, 1, 1, 400, 5.0)
        env = client.PointMassEnv(s, 5.0, 150.0)
        env.step(2)
        self.assertAlmostEqual(env.own.heading_deg, 0.0)
        self.assertAlmostEqual(env.own.y_m, 1000.0 + 7.72 * 5.0)
        env.step(4)  # +35 deg: 1.2 deg/s for 5 s
        self.assertAlmostEqual(env.own.heading_deg, 6.0)
        env.step(0)  # -35 deg: back to north (heading kept in [0, 360))
        self.assertAlmostEqual(angle_diff(env.own.heading_deg, 0.0), 0.0)
        self.assertTrue(0.0 <= env.own.heading_deg < 360.0)
        env.step(1)  # -15 deg, to port
        self.assertAlmostEqual(env.own.heading_deg, 360.0 - 15.0 * client.TURN_RATE_PER_RUDDER * 5)
        with self.assertRaises(ValueError):
            env.step(5)

    def test_observation_follows_sacmrls_layout_and_is_padded(self):
        s = client.setup_from_task(SCENARIO, 1, 1, 400, 5.0)
        env = client.PointMassEnv(s, 5.0, 150.0)
        o = env.observe(40)
        self.assertEqual((o.shape, o.dtype), ((40,), np.float32))
        expected = {
            0: 0.0, 1: 1.0,            # heading north
            2: 0.0, 8: 0.0,            # rudder midships, no yaw rate
            3: 0.0, 4: -2.0 / 3.0,     # x at the centre, y 2000 m south of it (half height 3000)
            5: 4.0, 6: 0.0, 7: 4.0,    # goal 4000 m dead ahead
            9: 1.0, 10: 1.0, 11: 1.0, 12: 1.0,  # every edge at least 1000 m away
            13: 1.0,                   # the target, within 4000 m sensor range
            14: 2.0, 15: 2.0,          # 2000 m ahead, 2000 m to starboard
            16: -7.72 / 10, 17: -0.5,  # closing: own 7.72 m/s north, target 5 m/s west
            18: math.hypot(2.0, 2.0),
        }
        for i, v in expected.items():
            self.assertAlmostEqual(float(o[i]), v, places=5, msg=f"feature {i}")
        d, t = client.cpa(2000.0, 2000.0, -5.0, -7.72)
        self.assertAlmostEqual(float(o[19]), d / 1000.0, places=5)
        self.assertAlmostEqual(float(o[20]), t / 600.0, places=5)
        self.assertTrue(np.all(o[len(client.OBS_FEATURES):] == 0.0))
        with self.assertRaisesRegex(ValueError, "obs_dim"):
            env.observe(len(client.OBS_FEATURES) - 1)
        # Turning: rudder and yaw rate at +1 for 35 deg to starboard.
        env.step(4)
        o = env.observe(40)
        self.assertAlmostEqual(float(o[2]), 1.0)
        self.assertAlmostEqual(float(o[8]), 1.0)

    def test_observation_scaling_comes_from_the_config(self):
        s = client.setup_from_task(SCENARIO, 1, 1, 400, 5.0)
        oc = client.ObsConfig.from_table({"distance_scale_m": 500.0, "clip": 3.0,
                                          "sensor_range_m": 2000.0})
        self.assertEqual((oc.distance_scale_m, oc.clip, oc.speed_scale_mps), (500.0, 3.0, 10.0))
        o = client.PointMassEnv(s, 5.0, 150.0, oc).observe(30)
        self.assertAlmostEqual(float(o[5]), 3.0)  # 8 clipped to 3
        # The target (2828 m away) is beyond the 2000 m sensor range: its entry is empty.
        np.testing.assert_array_equal(o[13:21], 0.0)

    def test_outcomes(self):
        s = client.setup_from_task(SCENARIO, 1, 1, 400, 5.0)
        # Goal: start 100 m short of it.
        env = client.PointMassEnv(
            client.dataclasses.replace(s, goal=(4000.0, 1100.0), target=None), 5.0, 150.0)
        r, done = env.step(2)
        self.assertTrue(done)
        self.assertEqual(env.outcome, client.GOAL)
        self.assertGreater(r, 10.0)
        with self.assertRaises(RuntimeError):
            env.step(2)
        # Collision: a target dead ahead coming at us.
        tgt = client.Ship("T", 4000.0, 1200.0, 180.0, 6.0)
        env = client.PointMassEnv(client.dataclasses.replace(s, target=tgt), 5.0, 150.0)
        while not env.step(2)[1]:
            pass
        self.assertEqual((env.outcome, env.collided_with), (client.VESSEL_COLLISION, "T"))
        self.assertLess(env.min_separation_m, 150.0)
        # Out of area: heading west near the west edge.
        own = client.Ship("A", 20.0, 3000.0, 270.0, 6.0)
        env = client.PointMassEnv(client.dataclasses.replace(s, own=own, target=None), 5.0, 150.0)
        env.step(2)
        self.assertEqual(env.outcome, client.OUT_OF_AREA)
        # Timeout.
        env = client.PointMassEnv(client.dataclasses.replace(s, target=None, max_steps=3), 5.0,
                                  150.0)
        self.assertEqual([env.step(2)[1] for _ in range(3)], [False, False, True])
        self.assertEqual(env.outcome, client.TIMEOUT)


class MetaRolloutTest(unittest.TestCase):
    def run_one(self, episodes=2, max_steps=10, chunk_steps=4):
        policy = FakePolicy()
        c = cfg(max_steps=max_steps, chunk_steps=chunk_steps)
        m = client.run_meta_rollout(pb, policy, Task(episodes=episodes), c, seed=3,
                                    worker_id="w")
        return m, policy, c

    def test_chunks_follow_the_proto_layouts(self):
        m, policy, c = self.run_one()
        steps = 2 * 10  # two timeouts of 10 steps (the fallback scenario is far from the goal)
        self.assertEqual(m.outcomes, [client.TIMEOUT, client.TIMEOUT])
        self.assertEqual(len(policy.requests), steps)
        self.assertEqual([ch.steps for ch in m.chunks], [4, 4, 4, 4, 4])
        self.assertEqual([ch.chunk_index for ch in m.chunks], list(range(5)))
        h = m.header
        self.assertEqual((h.task_id, h.n_chunks, h.agent_steps, h.vessel_steps),
                         (7, 5, steps, 2 * steps))
        self.assertEqual((h.importance_weight, list(h.z), h.from_nominal, h.worker_id),
                         (0.75, [0.1, 0.9], True, "w"))
        self.assertEqual(h.newest_policy_version, 3 + (steps - 1) // 5)
        for i, ch in enumerate(m.chunks):
            a = chunk_arrays(ch)
            self.assertEqual((ch.task_id, ch.n_vessels, ch.obs_dim, ch.hidden), (7, 3, 24, 6))
            # The oldest version that acted in the chunk (versions step up every 5 calls).
            self.assertEqual(ch.policy_version, 3 + (4 * i) // 5)
            # Slot 0 acts; the others are inactive with zero obs, action 0, log-prob 0.
            np.testing.assert_array_equal(a["active"][:, 0], 1.0)
            np.testing.assert_array_equal(a["active"][:, 1:], 0.0)
            np.testing.assert_array_equal(a["obs"][:, 1:], 0.0)
            np.testing.assert_array_equal(a["action"][:, 1:], 0)
            np.testing.assert_array_equal(a["behaviour_log_prob"][:, 1:], 0.0)
            np.testing.assert_array_equal(a["reward"][:, 1:], 0.0)
            np.testing.assert_array_equal(a["behaviour_log_prob"][:, 0], -1.5)
            np.testing.assert_array_equal(a["comm_mask"], 0.0)
            self.assertTrue(set(np.unique(a["done"])) <= {0.0, 1.0})
            # h0: slot 0 advanced once per step before the chunk; the others kept zeros.
            np.testing.assert_array_equal(a["h0"][0], float(4 * i))
            np.testing.assert_array_equal(a["h0"][1:], 0.0)
            np.testing.assert_array_equal(a["action"][:, 0], [(4 * i + k) % 5 for k in range(4)])

    def test_rl2_inputs_carry_across_episodes_and_start_fresh(self):
        m, policy, _ = self.run_one()
        arrs = [chunk_arrays(ch) for ch in m.chunks]
        cat = {k: np.concatenate([a[k] for a in arrs]) for k in arrs[0] if k != "h0"}
        # The task starts with no previous step; Act got no h.
        np.testing.assert_array_equal(cat["prev_action"][0], -1)
        np.testing.assert_array_equal(cat["prev_reward"][0], 0.0)
        np.testing.assert_array_equal(cat["prev_done"][0], 0.0)
        self.assertFalse(policy.requests[0].HasField("h"))
        self.assertTrue(policy.requests[1].HasField("h"))
        # Each step's prev_* are the previous step's action, reward and done (slot 0) ...
        np.testing.assert_array_equal(cat["prev_action"][1:, 0], cat["action"][:-1, 0])
        np.testing.assert_array_equal(cat["prev_reward"][1:, 0], cat["reward"][:-1, 0])
        np.testing.assert_array_equal(cat["prev_done"][1:, 0], cat["done"][:-1, 0])
        # ... across the episode boundary too (done at step 9, prev_done 1 at step 10).
        np.testing.assert_array_equal(np.flatnonzero(cat["done"][:, 0]), [9, 19])
        self.assertEqual(cat["prev_done"][10, 0], 1.0)
        # ... and never for the inactive slots.
        np.testing.assert_array_equal(cat["prev_action"][:, 1:], -1)
        # The recurrent state was not reset between the episodes.
        h_sent = client.array(pb, policy.requests[10].h, "h", (1, 3, 6))
        np.testing.assert_array_equal(h_sent[0, 0], 10.0)
        # The Act requests carried what the chunks recorded.
        obs_sent = client.array(pb, policy.requests[13].obs, "obs", (1, 3, 24))[0]
        np.testing.assert_array_equal(obs_sent, cat["obs"][13])
        self.assertEqual(len({r.seed for r in policy.requests}), len(policy.requests))

    def test_returns_and_episode_outcomes_agree_with_the_rewards(self):
        m, _, _ = self.run_one()
        rewards = np.concatenate([chunk_arrays(ch)["reward"][:, 0] for ch in m.chunks])
        self.assertAlmostEqual(float(rewards.sum()), m.meta_return, places=3)
        self.assertEqual(m.header.meta_return, m.meta_return)
        self.assertEqual(len(m.episodes), 2)
        total = 0.0
        for ep in m.episodes:
            self.assertEqual(ep.steps, 10)
            agent = ep.vessels[0]
            self.assertTrue(agent.is_agent)
            self.assertEqual(agent.controller, "policy")
            self.assertEqual(agent.outcome, pb.OUTCOME_TIMEOUT)
            self.assertEqual(agent.steps, 10)
            self.assertFalse(ep.vessels[1].is_agent)
            total += agent.episode_return
        self.assertAlmostEqual(total, m.meta_return, places=9)

    def test_a_lone_agent_counts_only_its_own_steps(self):
        alone = SCENARIO[:SCENARIO.index("[[vessels]]")] + SCENARIO[SCENARIO.rindex("[[vessels]]"):]
        m = client.run_meta_rollout(pb, FakePolicy(), Task(episodes=1, scenario_toml=alone),
                                    cfg(), seed=3, worker_id="w")
        self.assertEqual(len(m.episodes[0].vessels), 1)
        self.assertEqual(m.header.vessel_steps, m.header.agent_steps)
        self.assertEqual(m.episodes[0].vessels[0].min_separation_m, math.inf)
        o = client.array(pb, m.chunks[0].obs, "obs", (4, 3, 24))
        np.testing.assert_array_equal(o[:, 0, 13:], 0.0)  # no vessel entry

    def test_the_last_chunk_may_be_short_and_one_episode_works(self):
        m, _, _ = self.run_one(episodes=1, max_steps=7, chunk_steps=3)
        self.assertEqual([ch.steps for ch in m.chunks], [3, 3, 1])
        self.assertEqual(m.header.n_chunks, 3)
        msgs = list(client.messages(pb, m))
        self.assertEqual([x.WhichOneof("kind") for x in msgs],
                         ["header", "chunk", "chunk", "chunk"])


# ---------------------------------------------------------------------------------------------
# The gRPC loop against fakes
# ---------------------------------------------------------------------------------------------


class FakeScheduler(pbg.SchedulerServicer):
    def __init__(self):
        self.next_id = 100
        self.leased = set()
        self.reports = []

    def GetRunConfig(self, request, context):
        return pb.RunConfig(run_id="fake", max_vessels=2, obs_dim=21,
                            worker_toml="n_envs = 4\nchunk_steps = 8\n",
                            env_toml="max_steps = 12\ntime_step_s = 5.0\n")

    def Lease(self, request, context):
        self.next_id += 1
        self.leased.add(self.next_id)
        return pb.LeaseReply(tasks=[pb.Task(task_id=self.next_id, episodes=2, z=[0.5],
                                            importance_weight=1.0, scenario_toml=SCENARIO)])

    def Report(self, request, context):
        if request.task_id not in self.leased:
            context.abort(client_grpc().StatusCode.NOT_FOUND, "not leased")
        self.leased.discard(request.task_id)
        self.reports.append(request)
        return pb.ReportReply()


class FakeLearner(pbg.LearnerServicer):
    """Checks every pushed meta-rollout like the real gate does (shapes, dtypes, masks, chunk
    count, task leased); answers FAILED_PRECONDITION or another code for chosen pushes."""

    def __init__(self, scheduler, fail_with=None):
        self.scheduler = scheduler
        self.policy = FakePolicy(hidden=4)
        self.lock = threading.Lock()
        self.pushes = []
        self.heartbeats = []
        self.fail_with = fail_with or {}

    def Act(self, request, context):
        with self.lock:
            return self.policy(request)

    def Heartbeat(self, request, context):
        self.heartbeats.append(request)
        return pb.HeartbeatReply(policy_version=3)

    def PushTrajectories(self, request_iterator, context):
        grpc = client_grpc()
        msgs = list(request_iterator)
        n = len(self.pushes)
        self.pushes.append(msgs)
        if n in self.fail_with:
            context.abort(self.fail_with[n], f"push {n} refused")
        head = msgs[0]
        if head.WhichOneof("kind") != "header":
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "header first")
        h = head.header
        if len(msgs) - 1 != h.n_chunks or h.task_id not in self.scheduler.leased:
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, "n_chunks or task")
        bad = lambda what: context.abort(grpc.StatusCode.INVALID_ARGUMENT, what)  # noqa: E731
        if not (h.worker_id and h.z and h.episodes and h.importance_weight > 0):
            bad("header fields")
        if not all(0.0 <= z <= 1.0 for z in h.z):
            bad("z")
        active_steps, chunk_steps = 0, 0
        for i, m in enumerate(msgs[1:]):
            c = m.chunk
            if c.chunk_index != i or c.task_id != h.task_id or not 1 <= c.steps <= 8:
                bad(f"chunk {i}")
            if c.policy_version > h.newest_policy_version:
                bad("chunk policy_version newer than the header's")
            try:
                a = chunk_arrays(c)
            except ValueError as e:
                bad(str(e))
            if (c.n_vessels, c.obs_dim, c.hidden) != (2, 21, 4):
                bad("sizes")
            if not all(np.isfinite(v).all() for v in a.values()):
                bad("non-finite")
            for k in ("active", "done", "prev_done", "comm_mask"):
                if not set(np.unique(a[k])) <= {0.0, 1.0}:
                    bad(f"mask {k}")
            if a["action"].min() < 0 or a["action"].max() > 4 or a["prev_action"].min() < -1:
                bad("action")
            if a["behaviour_log_prob"].max() > 0.0:
                bad("log-prob")
            active_steps += int(a["active"].sum())
            chunk_steps += c.steps
        # The totals the real gate checks.
        if h.agent_steps != active_steps:
            bad("agent_steps")
        if h.vessel_steps != sum(v.steps for e in h.episodes for v in e.vessels):
            bad("vessel_steps")
        if chunk_steps != sum(e.steps for e in h.episodes):
            bad("episode steps")
        return pb.PushReply(policy_version=3)


def client_grpc():
    import grpc

    return grpc


@contextlib.contextmanager
def fake_servers(fail_with=None):
    grpc = client_grpc()
    server = grpc.server(futures.ThreadPoolExecutor(max_workers=4))
    sch = FakeScheduler()
    lrn = FakeLearner(sch, fail_with)
    pbg.add_SchedulerServicer_to_server(sch, server)
    pbg.add_LearnerServicer_to_server(lrn, server)
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    try:
        yield f"127.0.0.1:{port}", sch, lrn
    finally:
        server.stop(None)


def run_main(addr, n):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = client.main(["--scheduler", addr, "--learner", addr, "--meta-rollouts", str(n),
                          "--worker-id", "py-test", "--seed", "4", "--connect-timeout-s", "10",
                          "--insecure"])
    lines = out.getvalue().strip().splitlines()
    return rc, lines, json.loads(lines[-1]), err.getvalue()


class LoopTest(unittest.TestCase):
    def test_pushes_reports_and_heartbeats(self):
        with fake_servers() as (addr, sch, lrn):
            rc, lines, summary, err = run_main(addr, 3)
        self.assertEqual(rc, 0, err)
        self.assertEqual(len(lines), 4)  # one per meta-rollout, then the summary
        self.assertIn("accepted", lines[0])
        self.assertEqual((summary["pushed"], summary["accepted"], summary["rejected"]),
                         (3, 3, {}))
        self.assertEqual(summary["first_policy_version"], 3)
        self.assertEqual(len(sch.reports), 3)
        self.assertEqual(sch.leased, set())
        for r, msgs in zip(sch.reports, lrn.pushes):
            self.assertEqual(r.task_id, msgs[0].header.task_id)
            self.assertEqual(r.meta_return, msgs[0].header.meta_return)
            self.assertEqual(r.worker_id, "py-test")
            self.assertEqual(len(r.episodes), 2)
        self.assertTrue(all(h.transport == "external" for h in lrn.heartbeats))
        self.assertTrue(lrn.heartbeats[-1].leaving)
        self.assertGreater(lrn.heartbeats[-1].vessel_steps, 0)

    def test_a_stale_push_is_dropped_and_the_loop_goes_on(self):
        grpc = client_grpc()
        with fake_servers({1: grpc.StatusCode.FAILED_PRECONDITION}) as (addr, sch, lrn):
            rc, lines, summary, err = run_main(addr, 3)
        self.assertEqual(rc, 0, err)
        self.assertIn("dropped (FAILED_PRECONDITION", lines[1])
        self.assertEqual((summary["pushed"], summary["accepted"]), (3, 2))
        self.assertEqual(summary["rejected"], {"FAILED_PRECONDITION": 1})
        self.assertEqual(len(sch.reports), 3)  # the dropped task is still scored

    def test_any_other_error_exits_non_zero(self):
        grpc = client_grpc()
        with fake_servers({0: grpc.StatusCode.INVALID_ARGUMENT}) as (addr, sch, lrn):
            rc, lines, summary, err = run_main(addr, 3)
        self.assertEqual(rc, 1)
        self.assertIn("INVALID_ARGUMENT", err)
        self.assertIn("INVALID_ARGUMENT", summary["error"])
        self.assertEqual(len(lrn.pushes), 1)
        self.assertEqual(sch.reports, [])

    def test_no_server_exits_non_zero(self):
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = client.main(["--scheduler", "127.0.0.1:1", "--learner", "127.0.0.1:1",
                              "--connect-timeout-s", "0.5", "--insecure"])
        self.assertEqual(rc, 1)
        self.assertIn("did not answer", err.getvalue())

    def test_tls_and_a_token_are_required_and_insecure_only_on_loopback(self):
        def run(args):
            out, err = io.StringIO(), io.StringIO()
            env = {k: os.environ.pop(k) for k in list(os.environ) if k.startswith("SACMRL_")}
            try:
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    rc = client.main(args + ["--connect-timeout-s", "0.5"])
            finally:
                os.environ.update(env)
            return rc, err.getvalue()

        rc, err = run(["--scheduler", "127.0.0.1:1", "--learner", "127.0.0.1:1"])
        self.assertEqual(rc, 1)
        self.assertIn("--tls-ca", err)
        rc, err = run(["--scheduler", "10.0.0.1:1", "--learner", "127.0.0.1:1", "--insecure"])
        self.assertEqual(rc, 1)
        self.assertIn("loopback", err)
        self.assertTrue(client.is_loopback("[::1]:5") and client.is_loopback("localhost:1"))
        self.assertFalse(client.is_loopback("scheduler:50051"))


class StubTest(unittest.TestCase):
    def test_stubs_are_generated_into_a_digest_folder(self):
        import tempfile

        with tempfile.TemporaryDirectory() as d:
            out = client.ensure_stubs(client.PROTO_FILE, Path(d))
            self.assertEqual(out, client.stub_dir(client.PROTO_FILE, Path(d)))
            self.assertTrue((out / "sacmrl" / "v1" / "sacmrl_pb2.py").is_file())
            self.assertTrue((out / "sacmrl" / "v1" / "sacmrl_pb2_grpc.py").is_file())
            self.assertEqual(client.ensure_stubs(client.PROTO_FILE, Path(d)), out)
            self.assertEqual([p.name for p in Path(d).iterdir()], [out.name])


if __name__ == "__main__":
    unittest.main()
