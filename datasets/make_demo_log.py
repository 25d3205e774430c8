#!/usr/bin/env python3
"""Write datasets/pendulum-stream.mcap, the log the example pipeline ingests.

    .venv/bin/python datasets/make_demo_log.py

A simulated two-joint arm logged the way a ROS 2 robot logs: ROS 2 CDR
messages written with mcap-ros2-support, `/joint_states`
(sensor_msgs/msg/JointState) at 100 Hz, torque commands `/cmd`
(std_msgs/msg/Float64MultiArray) at 20 Hz from a noisy PD controller driving
the arm to a random target, `/reward` (std_msgs/msg/Float64, minus the
distance to the target) after each command, and `/episode`
(lvrep_msgs/msg/EpisodeEvent) closing each episode: after 100 commands
(time limit, terminated=false) or when a joint leaves its range
(terminated=true). One episode loses its joint states for 120 ms, as a real
bus dropout would, so ingest has steps to drop. Deterministic (fixed seed).
"""

from pathlib import Path

import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

SEP = "=" * 80
JOINT_STATE = f"""std_msgs/Header header
string[] name
float64[] position
float64[] velocity
float64[] effort
{SEP}
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
{SEP}
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
MULTI_ARRAY = f"""MultiArrayLayout layout
float64[] data
{SEP}
MSG: std_msgs/MultiArrayLayout
MultiArrayDimension[] dim
uint32 data_offset
{SEP}
MSG: std_msgs/MultiArrayDimension
string label
uint32 size
uint32 stride
"""
FLOAT64 = "float64 data\n"
EPISODE_EVENT = "string event\nbool terminated\n"

PHYSICS_DT = 0.002          # 500 Hz integration
STATE_EVERY = 5             # joint states at 100 Hz
CMD_EVERY = 25              # commands at 20 Hz
STEPS = 100                 # commands per episode
EPISODES = 12
LIMIT = 2.6                 # joint range, rad


def main() -> None:
    rng = np.random.default_rng(7)
    out = Path(__file__).resolve().parent / "pendulum-stream.mcap"
    t_ns = 1_717_000_000_000_000_000
    with open(out, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        s_js = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        s_cmd = w.register_msgdef("std_msgs/msg/Float64MultiArray", MULTI_ARRAY)
        s_rew = w.register_msgdef("std_msgs/msg/Float64", FLOAT64)
        s_ep = w.register_msgdef("lvrep_msgs/msg/EpisodeEvent", EPISODE_EVENT)
        for ep in range(EPISODES):
            q = rng.uniform(-0.5, 0.5, 2)
            dq = np.zeros(2)
            target = rng.uniform(-1.5, 1.5, 2)
            gains = rng.uniform(2.0, 6.0)
            dropout = (ep == 5)
            torque = np.zeros(2)
            terminated = False
            for tick in range(STEPS * CMD_EVERY):
                t = t_ns + tick * int(PHYSICS_DT * 1e9)
                if tick % STATE_EVERY == 0 and not (dropout and 1000 <= tick < 1060):
                    sec, nsec = divmod(t, 1_000_000_000)
                    w.write_message("/joint_states", s_js, {
                        "header": {"stamp": {"sec": sec % 2**31, "nanosec": nsec}, "frame_id": "arm"},
                        "name": ["shoulder", "elbow"],
                        "position": [float(x) for x in q],
                        "velocity": [float(x) for x in dq],
                        "effort": [float(x) for x in torque],
                    }, log_time=t, publish_time=t)
                if tick % CMD_EVERY == 0:
                    torque = np.clip(gains * (target - q) - 0.8 * dq + rng.normal(0, 0.6, 2), -3, 3)
                    w.write_message("/cmd", s_cmd, {
                        "layout": {"dim": [{"label": "joint", "size": 2, "stride": 2}], "data_offset": 0},
                        "data": [float(x) for x in torque],
                    }, log_time=t, publish_time=t)
                # Damped pendulum joints with gravity on the shoulder.
                ddq = torque - 0.3 * dq - np.array([2.0 * np.sin(q[0]), 0.0])
                dq = dq + PHYSICS_DT * ddq
                q = q + PHYSICS_DT * dq
                if tick % CMD_EVERY == CMD_EVERY - 1:
                    tr = t + 1_000_000
                    w.write_message("/reward", s_rew, {"data": float(-np.linalg.norm(q - target))},
                                    log_time=tr, publish_time=tr)
                if np.any(np.abs(q) > LIMIT):
                    terminated = True
                    end_tick = tick
                    break
            else:
                end_tick = STEPS * CMD_EVERY - 1
            te = t_ns + end_tick * int(PHYSICS_DT * 1e9) + 1_500_000
            w.write_message("/episode", s_ep, {"event": "end", "terminated": terminated}, log_time=te, publish_time=te)
            t_ns = te + 500_000_000  # half a second between episodes
        w.finish()
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
