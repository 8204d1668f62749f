#!/usr/bin/env python3
"""Reads the MCAP file of `skein run ... --mcap FILE` with the Python `mcap` package (an
independent reader) and checks it against the run's other outputs.

    python3 check_mcap.py RUN.mcap OUT_DIR SCENARIO.toml

OUT_DIR holds the same run's summary.json and trajectory.csv; SCENARIO.toml is its scenario
(for simulation.record_every; 1 when absent, or summary.json's when skein chose it). Checked:

- every channel: topic, schema name, schema encoding `jsonschema`, message encoding `json`,
  and the set of channels expected for the run's agents and obstacles;
- messages per channel = frames the run recorded: steps // record_every + 1, plus the last
  step when record_every does not divide steps (from summary.json and the scenario), which must
  also be the number of rows of trajectory.csv;
- log and publish times = t * 1e9 ns (within 1 ns) and each message's timestamp {sec, nsec};
- for a sample of frames, decoded JSON against trajectory.csv at the same time, exactly:
  agent positions (/agents spheres and /agents/<i>/pose), references, the closest pair at the
  sample and its distance, the filter's per-agent activity (u != uhat) and its size, the
  topology and the end points of its segments;
- for those frames, the step's closest approach over its hold (a run measured between
  samples) against this script's own: every pair's parabola from the row's p, v and the
  acceleration the plants integrate (u, or the actuator's output plus the wind), sampled
  densely and refined by golden-section search, to 1e-9 m; at the last frame, or for a run
  measured at the samples, the sample's closest pair;
- the sampled messages validate against the JSON schema stored with their channel (with the
  `jsonschema` package);
- the smallest /metrics.closest_m is summary.json's min_distance_m, and the smallest
  closest_sampled_m its min_distance_sampled_m, when every step is recorded.

Exits 1 with a message on the first failed check; prints "check_mcap: ok ..." otherwise.
"""

import csv
import json
import math
import sys
import tomllib

import jsonschema
from mcap.reader import make_reader


def fail(msg):
    print(f"check_mcap: FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def check(cond, msg):
    if not cond:
        fail(msg)


def hold_min(dp, dv, da, dt, m=2000):
    """The smallest ||dp + dv t + da t^2 / 2|| over t in [0, dt] and where: m + 1 samples, then a
    golden-section search on the two intervals around the best one."""

    def dist(t):
        return math.sqrt(sum((dp[k] + dv[k] * t + 0.5 * da[k] * t * t) ** 2 for k in range(3)))

    best = min((dist(dt * k / m), k) for k in range(m + 1))
    lo, hi = dt * max(best[1] - 1, 0) / m, dt * min(best[1] + 1, m) / m
    phi = (math.sqrt(5.0) - 1.0) / 2.0
    for _ in range(100):
        x1, x2 = hi - phi * (hi - lo), lo + phi * (hi - lo)
        if dist(x1) <= dist(x2):
            hi = x2
        else:
            lo = x1
    t = 0.5 * (lo + hi)
    return min((dist(t), t), (best[0], dt * best[1] / m))


def main():
    if len(sys.argv) != 4:
        fail("usage: check_mcap.py RUN.mcap OUT_DIR SCENARIO.toml")
    path, out_dir, scenario_path = sys.argv[1:]
    summary = json.load(open(f"{out_dir}/summary.json"))
    with open(scenario_path, "rb") as fh:
        scenario = tomllib.load(fh)
    # summary.json names record_every when skein chose it (a large run whose file sets none).
    record_every = summary.get("record_every", scenario.get("simulation", {}).get("record_every", 1))
    obstacles = scenario.get("safety", {}).get("obstacles", [])
    n = summary["agents"]
    steps = summary["steps"]
    check(summary["status"] == "completed", f"run status {summary['status']}")
    frames = steps // record_every + 1 + (1 if steps % record_every else 0)

    with open(f"{out_dir}/trajectory.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, rows = rows[0], rows[1:]
    col = {name: k for k, name in enumerate(header)}
    check(len(rows) == frames, f"trajectory.csv has {len(rows)} rows, expected {frames} frames")
    by_time = {float(r[0]): r for r in rows}
    check(len(by_time) == len(rows), "trajectory.csv times are not distinct")

    def vec(row, q, i):
        return [float(row[col[f"{q}{i}_{ax}"]]) for ax in "xyz"]

    continuous = summary["measured"] == "continuous (exact under zero-order hold)"
    check(continuous or summary["measured"] == "samples", f"measured {summary['measured']}")
    dt = summary["dt_s"]
    perturbed_plant = "adel_x1" in col

    def accel(row, i):
        # What the plant integrates over the hold: the command, or the actuator's output plus the wind.
        if perturbed_plant:
            return [float(row[col[f"adel_{ax}{i}"]]) + float(row[col[f"wind_{ax}{i}"]]) for ax in "xyz"]
        return vec(row, "u", i)

    expected = {
        "/agents": "foxglove.SceneUpdate",
        "/references": "foxglove.SceneUpdate",
        "/topology": "foxglove.SceneUpdate",
        "/metrics": "skein.Metrics",
        "/cbf": "skein.Cbf",
    }
    if n <= 50:
        for i in range(1, n + 1):
            expected[f"/agents/{i}/pose"] = "foxglove.PoseInFrame"
    if obstacles:
        expected["/obstacles"] = "foxglove.SceneUpdate"

    with open(path, "rb") as fh:
        reader = make_reader(fh)
        s = reader.get_summary()
        check(s is not None, "no summary section")
        topics = {c.topic: c for c in s.channels.values()}
        check(set(topics) == set(expected), f"channels {sorted(topics)}, expected {sorted(expected)}")
        for topic, schema_name in expected.items():
            c = topics[topic]
            sc = s.schemas[c.schema_id]
            check(sc.name == schema_name, f"{topic}: schema {sc.name}, expected {schema_name}")
            check(sc.encoding == "jsonschema", f"{topic}: schema encoding {sc.encoding}")
            check(c.message_encoding == "json", f"{topic}: message encoding {c.message_encoding}")
        validators = {
            sid: jsonschema.Draft7Validator(json.loads(sc.data)) for sid, sc in s.schemas.items()
        }
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        check(meta["skein"]["agents"] == str(n), "metadata agents")

        counts = {t: 0 for t in expected}
        times = {t: [] for t in expected}
        # A sample of frames, decoded: first, last and every k-th, by CSV time.
        sample_every = max(1, frames // 25)
        sample_t = {float(rows[k][0]) for k in range(0, frames, sample_every)} | {float(rows[-1][0])}
        decoded = {}
        min_closest = min_sampled = math.inf
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic = channel.topic
            counts[topic] += 1
            check(message.publish_time == message.log_time, f"{topic}: publish_time != log_time")
            times[topic].append(message.log_time)
            if topic == "/metrics":
                d = json.loads(message.data)
                if d["closest_m"] is not None:
                    min_closest = min(min_closest, d["closest_m"])
                    min_sampled = min(min_sampled, d["closest_sampled_m"])
            if topic == "/obstacles":
                d = json.loads(message.data)
                validators[schema.id].validate(d)
                check(len(d["entities"]) == len(obstacles), "/obstacles: one entity per obstacle")
                continue
            t_ns = message.log_time
            # The CSV row at this time.
            if topic in ("/metrics",):
                pass
            key = None
            for t in sample_t:
                if abs(t * 1e9 - t_ns) <= 1.0:
                    key = t
                    break
            if key is None:
                continue
            d = json.loads(message.data)
            validators[schema.id].validate(d)
            decoded.setdefault(key, {})[topic] = d

    for topic in expected:
        want = 1 if topic == "/obstacles" else frames
        check(counts[topic] == want, f"{topic}: {counts[topic]} messages, expected {want}")
        check(s.statistics.channel_message_counts[topics[topic].id] == want, f"{topic}: statistics count")
        check(times[topic] == sorted(times[topic]), f"{topic}: log times out of order")
    csv_ns = [float(r[0]) * 1e9 for r in rows]
    for topic in expected:
        if topic == "/obstacles":
            continue
        for got, want in zip(times[topic], csv_ns):
            check(abs(got - want) <= 1.0, f"{topic}: log time {got} ns, trajectory.csv t = {want / 1e9} s")

    check(set(decoded) == sample_t, f"sampled frames not all found: {len(decoded)} of {len(sample_t)}")
    ds = summary["safety_distance_m"]
    for t, msgs in sorted(decoded.items()):
        row = by_time[t]
        check(set(msgs) == set(expected) - {"/obstacles"}, f"t = {t}: topics {sorted(msgs)}")
        t_ns = round(t * 1e9)

        def stamp_ok(st, where):
            check(abs(st["sec"] * 1_000_000_000 + st["nsec"] - t * 1e9) <= 1.0, f"{where}: timestamp {st} at t = {t}")

        ents = msgs["/agents"]["entities"]
        check(len(ents) == n, f"t = {t}: {len(ents)} agent entities")
        acting_csv = []
        for i in range(1, n + 1):
            e = ents[i - 1]
            check(e["id"] == f"agent/{i}" and e["frame_id"] == "world", f"t = {t}: entity {e['id']}")
            stamp_ok(e["timestamp"], f"/agents {i}")
            sp = e["spheres"][0]
            pos = [sp["pose"]["position"][a] for a in "xyz"]
            check(pos == vec(row, "p", i), f"t = {t}: agent {i} at {pos}, trajectory.csv {vec(row, 'p', i)}")
            check(sp["size"]["x"] == ds, f"t = {t}: sphere diameter {sp['size']['x']}, D_s = {ds}")
            if f"/agents/{i}/pose" in msgs:
                pm = msgs[f"/agents/{i}/pose"]
                stamp_ok(pm["timestamp"], f"/agents/{i}/pose")
                pos = [pm["pose"]["position"][a] for a in "xyz"]
                check(pos == vec(row, "p", i), f"t = {t}: pose {i} {pos}")
            u, uh = vec(row, "u", i), vec(row, "uhat", i)
            acting = u != uh
            acting_csv.append(acting)
            state = {m["key"]: m["value"] for m in e["metadata"]}["filter"]
            check(state == ("acting" if acting else "free"), f"t = {t}: agent {i} filter {state}")
        refs = msgs["/references"]["entities"][0]["spheres"]
        for i in range(1, n + 1):
            pos = [refs[i - 1]["pose"]["position"][a] for a in "xyz"]
            check(pos == vec(row, "r", i), f"t = {t}: reference {i}")

        m = msgs["/metrics"]
        stamp_ok(m["timestamp"], "/metrics")
        check(m["t_s"] == t, f"/metrics t_s {m['t_s']} at {t}")
        check(str(m["topology"]) == row[col["topology"]], f"t = {t}: topology {m['topology']}")
        if n >= 2:
            best = min(
                (math.dist(vec(row, "p", i), vec(row, "p", j)), i, j)
                for i in range(1, n + 1)
                for j in range(i + 1, n + 1)
            )
            got = m["closest_sampled_m"]
            check(abs(got - best[0]) <= 1e-12 * max(1.0, best[0]), f"t = {t}: closest at the sample {got} vs {best[0]}")
            check(m["closest_sampled_pair"] == [best[1], best[2]], f"t = {t}: pair {m['closest_sampled_pair']} vs {best[1:]}")
            last = t == float(rows[-1][0])
            if continuous and not last:
                # Record every step for the hold to be this row's: the summary says so below.
                sub = lambda q, i, j: [x - y for x, y in zip(q(i), q(j))]
                hold = min(
                    hold_min(
                        sub(lambda k: vec(row, "p", k), i, j),
                        sub(lambda k: vec(row, "v", k), i, j),
                        sub(lambda k: accel(row, k), i, j),
                        dt,
                    )
                    + (i, j)
                    for i in range(1, n + 1)
                    for j in range(i + 1, n + 1)
                )
                check(abs(m["closest_m"] - hold[0]) <= 1e-9, f"t = {t}: closest over the hold {m['closest_m']} vs {hold[0]}")
                check(m["closest_pair"] == [hold[2], hold[3]], f"t = {t}: hold pair {m['closest_pair']} vs {hold[2:]}")
                # The time: where the pair is at that distance (τ itself is ill-conditioned where
                # the distance is flat).
                tau = m["closest_time_s"] - t
                check(-1e-9 <= tau <= dt + 1e-9, f"t = {t}: closest at {m['closest_time_s']}, outside the hold")
                i, j = hold[2], hold[3]
                dp = [x - y for x, y in zip(vec(row, "p", i), vec(row, "p", j))]
                dv = [x - y for x, y in zip(vec(row, "v", i), vec(row, "v", j))]
                da = [x - y for x, y in zip(accel(row, i), accel(row, j))]
                at = math.sqrt(sum((dp[k] + dv[k] * tau + 0.5 * da[k] * tau * tau) ** 2 for k in range(3)))
                check(abs(at - hold[0]) <= 1e-9, f"t = {t}: the pair is {at} m apart at closest_time_s, not {hold[0]}")
            else:
                check(m["closest_m"] == got and m["closest_pair"] == m["closest_sampled_pair"], f"t = {t}: at the sample")
                check(m["closest_time_s"] == t, f"t = {t}: closest_time_s {m['closest_time_s']}")
            check(m["closest_m"] <= got, f"t = {t}: closest over the step {m['closest_m']} above the sample's {got}")
        err = max(math.dist(vec(row, "p", i), vec(row, "r", i)) for i in range(1, n + 1))
        check(abs(m["max_tracking_error_m"] - err) <= 1e-12 * max(1.0, err), f"t = {t}: tracking error")

        c = msgs["/cbf"]
        check(c["acting"] == acting_csv, f"t = {t}: /cbf acting {c['acting']} vs csv {acting_csv}")
        check(c["acting_count"] == sum(acting_csv), f"t = {t}: acting_count")
        for i in range(1, n + 1):
            du = math.dist(vec(row, "u", i), vec(row, "uhat", i))
            check(abs(c["correction_mps2"][i - 1] - du) <= 1e-12 * max(1.0, du), f"t = {t}: correction {i}")
        check(c["active"] == any(acting_csv) or not c["enabled"], f"t = {t}: /cbf active")

        topo = msgs["/topology"]["entities"][0]
        tm = {x["key"]: x["value"] for x in topo["metadata"]}
        check(tm["topology"] == row[col["topology"]], f"t = {t}: /topology {tm['topology']}")
        line = topo["lines"][0]
        check(line["type"] == 2, "LINE_LIST")
        pts = [[p[a] for a in "xyz"] for p in line["points"]]
        check(len(pts) % 2 == 0 and pts, f"t = {t}: {len(pts)} line points")
        positions = [vec(row, "p", i) for i in range(1, n + 1)]
        for p in pts:
            check(p in positions, f"t = {t}: segment end {p} is no agent's position")

    if record_every == 1:
        check(min_closest == summary["min_distance_m"], f"min closest_m {min_closest} vs summary {summary['min_distance_m']}")
        check(
            min_sampled == summary["min_distance_sampled_m"],
            f"min closest_sampled_m {min_sampled} vs summary {summary['min_distance_sampled_m']}",
        )
    else:
        check(min_closest >= summary["min_distance_m"], "recorded closest below the run's minimum")
    total = sum(counts.values())
    print(
        f"check_mcap: ok: {len(expected)} channels, {total} messages, {frames} frames each "
        f"(steps {steps}, record_every {record_every}), {len(decoded)} frames decoded against trajectory.csv"
    )


if __name__ == "__main__":
    main()
