#!/usr/bin/env python3
"""Regenerates the malformed-scenario corpus: each case is a mutation of BASE with the
exit status and output fragments `skein validate` must give ({L:needle} is the line of the
first line containing needle, {L2:…} the second, {C:…} its column, {F} the file name).
Run: python3 crates/skein-cli/tests/malformed/generate.py"""
import re, os
BASE = '''name = "base"

[gains]
k1 = 1.0
k2 = 2.0
k3 = 0.5
k4 = 1.0

[[agents]]
p = [0.0, 0.0, 2.0]
[[agents]]
p = [3.0, 0.0, 2.0]
[[agents]]
p = [6.0, 0.0, 2.0]

[[topologies]]
kind = "edges"
name = "tree"
edges = [[1, 2], [2, 3]]

[[topologies]]
kind = "ring"
name = "ring"

[switching]
kind = "periodic"
cycle = ["tree", "ring"]
dwell_s = 2.0

[[phases]]
start_s = 0.0
centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }
shape = { kind = "line", spacing = 3.0, direction = [1.0, 0.0, 0.0] }

[[phases]]
start_s = 10.0
centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }
shape = { kind = "polygon", radius = 3.0 }
transition = { kind = "smooth", duration_s = 4.0 }

[safety]
gamma = 2.0
safety_distance_m = 2.0

[simulation]
dt_s = 0.01
duration_s = 20.0
windows = [[15.0, 20.0]]
'''
def sub(a, b, count=1):
    def f(t):
        assert a in t, a
        return t.replace(a, b, count)
    return f
def chain(*fs):
    def f(t):
        for g in fs: t = g(t)
        return t
    return f
PH1 = 'start_s = 10.0'
cases = [
 # (file, description, transform, [fragments with {L:needle} / {C:needle}], status)
 ("valid-base", "The valid scenario every other case here is a mutation of.", lambda t: t, [], 0),
 ("unknown-agent-id", "An edge names agent 7 in a three-agent scenario.", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 7]]"),
  ["{F}:{L:[2, 7]}:22: topologies[0].edges[1][1]: unknown agent id: agent 7 does not exist: expected an agent id in 1..=3"], 2),
 ("agent-id-zero", "Agents are numbered from 1; 0 is not an agent.", sub("edges = [[1, 2], [2, 3]]", "edges = [[0, 2], [2, 3]]"),
  ["topologies[0].edges[0][0]: unknown agent id: agent 0 does not exist", "agents are numbered from 1"], 2),
 ("self-loop", "An edge from agent 2 to itself.", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 2]]"),
  ["{F}:{L:[2, 2]}:18: topologies[0].edges[1]: self-loop: agent 2 cannot receive from itself: expected [from, to] with from ≠ to, found [2, 2]"], 2),
 ("negative-weight", "A negative edge weight.", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3]]\nweights = [1.0, -0.5]"),
  ["{F}:{L:weights}:17: topologies[0].weights[1]: an edge weight must be positive: expected a number > 0, found -0.5"], 2),
 ("nan-weight", "A NaN edge weight (TOML writes it `nan`).", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3]]\nweights = [nan, 1.0]"),
  ["{F}:{L:weights}:12: topologies[0].weights[0]: an edge weight must be a finite number: expected a finite number, found NaN"], 2),
 ("weight-count", "Three weights for two edges.", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, 3]]\nweights = [1.0, 1.0, 1.0]"),
  ["topologies[0].weights: one weight per edge: expected 2 weights, found 3 weights"], 2),
 ("inf-gain", "An infinite gain.", sub("k2 = 2.0", "k2 = inf"),
  ["{F}:{L:k2 = inf}:6: gains.k2: gain k2 must be a finite number: expected a finite number, found inf"], 2),
 ("negative-gain", "A negative gain.", sub("k3 = 0.5", "k3 = -0.5"),
  ["{F}:{L:k3 = -0.5}:6: gains.k3: gain k3 must not be negative: expected a number ≥ 0, found -0.5"], 2),
 ("negative-time", "A phase that starts at a negative time.", sub(PH1, "start_s = -10.0"),
  ["{F}:{L:-10.0}:11: phases[1].start_s: a phase start is negative: expected a time ≥ 0 s, found -10 s"], 2),
 ("negative-dwell", "A negative dwell.", sub("dwell_s = 2.0", "dwell_s = -2.0"),
  ["switching.dwell_s: the dwell must be positive: expected a number > 0, found -2"], 2),
 ("no-spanning-tree-consensus", "With k1 = k2 = 0 (pure consensus) every topology needs a spanning tree.",
  chain(sub("k1 = 1.0", "k1 = 0.0"), sub("k2 = 2.0", "k2 = 0.0"), sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2]]")),
  ["{F}:{L:[[topologies]]}:1: topologies[0]: topology `tree` has no directed spanning tree: agents 1, 3 receive from nobody, so they cannot agree: expected a spanning tree (needed when k1 = k2 = 0), found none"], 2),
 ("no-spanning-tree-warning", "With k1, k2 > 0 a topology without a spanning tree is only a warning.",
  sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2]]"),
  ["warning: {F}:{L:[[topologies]]}:1: topologies[0]: topology `tree` has no directed spanning tree", "ok — `base`"], 0),
 ("phases-out-of-order", "The second phase starts before the first.", chain(sub(PH1, "start_s = 0.0"),),
  ["{F}:{L2:start_s = 0.0}:11: phases[1].start_s: phases are out of order: expected a start after phases[0].start_s = 0 s, found 0 s"], 2),
 ("first-phase-late", "The first phase must start at 0 s.", sub("start_s = 0.0", "start_s = 1.0"),
  ["phases[0].start_s: the first phase must start at 0 s: expected 0, found 1 s"], 2),
 ("dwell-shorter-than-dt", "A dwell of 5 ms with dt = 10 ms.", sub("dwell_s = 2.0", "dwell_s = 0.005"),
  ["{F}:{L:dwell_s}:11: switching.dwell_s: the dwell is shorter than one step: expected at least dt = 0.01 s, found 0.005 s"], 2),
 ("dwell-off-grid", "A dwell that is not a whole number of steps.", sub("dwell_s = 2.0", "dwell_s = 2.005"),
  ["switching.dwell_s: the dwell is not a multiple of dt: expected a multiple of dt = 0.01 s, found 2.005 s", "nearest steps: 2 s and 2.01 s"], 2),
 ("switch-off-grid", "A switching instant between two steps.",
  sub('kind = "periodic"\ncycle = ["tree", "ring"]\ndwell_s = 2.0', 'kind = "table"\nentries = [{ time_s = 0.0, topology = "tree" }, { time_s = 3.333, topology = "ring" }]'),
  ["{F}:{L:entries}:{C:3.333}: switching.entries[1].time_s: a switching instant is not a multiple of dt: expected a multiple of dt = 0.01 s, found 3.333 s"], 2),
 ("table-out-of-order", "Switching table entries must increase.",
  sub('kind = "periodic"\ncycle = ["tree", "ring"]\ndwell_s = 2.0', 'kind = "table"\nentries = [{ time_s = 0.0, topology = "tree" }, { time_s = 5.0, topology = "ring" }, { time_s = 4.0, topology = "tree" }]'),
  ["switching.entries[2].time_s: switching table entries are out of order: expected a time after entries[1] (5 s), found 4 s"], 2),
 ("phase-off-grid", "A phase start between two steps.", sub(PH1, "start_s = 10.004"),
  ["phases[1].start_s: a phase start is not a multiple of dt"], 2),
 ("initial-too-close", "Agents 1 and 2 start 1 m apart, closer than D_s = 2 m.", sub("p = [3.0, 0.0, 2.0]", "p = [1.0, 0.0, 2.0]"),
  ["{F}:{L:p = [1.0}:1: agents[1].p: agents 1 and 2 start closer than the safety distance D_s: expected at least safety.safety_distance_m = 2 m, found 1.0000 m"], 2),
 ("start-inside-obstacle", "An agent starts inside an obstacle.", sub("safety_distance_m = 2.0", "safety_distance_m = 2.0\nobstacles = [{ centre = [6.0, 0.5, 2.0], radius = 1.0 }]"),
  ["agents[2].p: agent 3 starts inside obstacle safety.obstacles[0]: expected at least 1 m from its centre, found 0.5000 m"], 2),
 ("start-below-floor", "An agent starts below the floor.", sub("safety_distance_m = 2.0", "safety_distance_m = 2.0\naltitude_min_m = 2.5"),
  ["agents[0].p[2]: agent 1 starts below the floor: expected z ≥ safety.altitude_min_m = 2.5 m, found 2 m"], 2),
 ("nan-position", "NaN in a position.", sub("p = [6.0, 0.0, 2.0]", "p = [6.0, nan, 2.0]"),
  ["{F}:{L:nan}:11: agents[2].p[1]: a position (m) must be a finite number: expected a finite number, found NaN"], 2),
 ("inf-duration", "An infinite duration.", sub("duration_s = 20.0", "duration_s = inf"),
  ["simulation.duration_s: the duration must be a finite number: expected a finite number, found inf"], 2),
 ("nan-centre", "NaN in a centre trajectory.", sub("velocity = [0.5, 0.0, 0.0] }\nshape = { kind = \"polygon\"", "velocity = [0.5, -nan, 0.0] }\nshape = { kind = \"polygon\""),
  ["phases[1].centre.velocity[1]: a velocity (m/s) must be a finite number: expected a finite number, found NaN"], 2),
 ("huge-position", "A position far beyond anything a formation flies.", sub("p = [6.0, 0.0, 2.0]", "p = [6.0e300, 0.0, 2.0]"),
  ["agents[2].p[0]: a position (m) is out of range: expected at most 1e6 in magnitude, found 6000000000000000"], 2),
 ("missing-required-key", "The simulation table lacks its duration.", sub("duration_s = 20.0\n", ""),
  ["{F}:{L:[simulation]}:1: simulation: missing required key `duration_s`: expected a `duration_s` key in this table, found none"], 2),
 ("missing-gains", "No [gains] table.", sub("[gains]\nk1 = 1.0\nk2 = 2.0\nk3 = 0.5\nk4 = 1.0\n", ""),
  ["missing required key `gains`"], 2),
 ("empty-file", "An empty file.", lambda t: "", ["missing required key `name`"], 2),
 ("unknown-key-typo", "A misspelt shape key.", sub("radius = 3.0", "raduis = 3.0"),
  ["{F}:{L:raduis}:{C:raduis}: phases[1].shape.raduis: unknown key `raduis`: expected one of radius, phase_deg, found `raduis` (did you mean `radius`?)"], 2),
 ("unknown-table", "A misspelt top-level table.", sub("[simulation]", "[simulaton]"),
  ["{F}:{L:simulaton}:2: simulaton: unknown key `simulaton`", "did you mean `simulation`?"], 2),
 ("unknown-kind", "A misspelt topology kind.", sub('kind = "ring"', 'kind = "rign"'),
  ["{F}:{L:rign}:8: topologies[1].kind: unknown value `rign`: expected one of edges, ring, star, complete, line, k-nearest, random, found `rign` (did you mean `ring`?)"], 2),
 ("unknown-safety-key", "A key the safety table does not have.", sub("gamma = 2.0", "gama = 2.0"),
  ["safety.gama: unknown key `gama`", "did you mean `gamma`?"], 2),
 ("unknown-topology-name", "The switching cycle names a topology that is not defined.", sub('cycle = ["tree", "ring"]', 'cycle = ["tree", "rings"]'),
  ["{F}:{L:rings}:{C:\"rings}: switching.cycle[1]: the switching signal names topology `rings`, which is not defined: expected one of `tree`, `ring`, found `rings` (did you mean `ring`?)"], 2),
 ("wrong-type", "The name is a number.", sub('name = "base"', 'name = 3'),
  ["{F}:{L:name = 3}:8: name: wrong type: expected a string, found integer `3`"], 2),
 ("wrong-type-nested", "An agent id written as a string.", sub("edges = [[1, 2], [2, 3]]", 'edges = [[1, 2], [2, "3"]]'),
  ["{F}:{L:\"3\"}:{C:\"3\"}: topologies[0].edges[1][1]: wrong type: expected a non-negative integer, found string \"3\""], 2),
 ("negative-agent-id", "A negative agent id cannot be parsed as an id.", sub("edges = [[1, 2], [2, 3]]", "edges = [[1, 2], [2, -3]]"),
  ["topologies[0].edges[1][1]: invalid value: expected a non-negative integer, found integer `-3`"], 2),
 ("wrong-array-length", "A position with two coordinates.", sub("p = [3.0, 0.0, 2.0]", "p = [3.0, 0.0]"),
  ["{F}:{L:p = [3.0, 0.0]}:5: agents[1].p: wrong number of elements: expected an array of length 3, found 2 elements"], 2),
 ("too-many-steps", "A run of 10⁹ steps.", sub("duration_s = 20.0", "duration_s = 1e7"),
  ["simulation.duration_s: too many steps to run: expected at most 100000000 steps, found 1.000e9 steps"], 2),
 ("duration-off-grid", "A duration that is not a whole number of steps.", sub("duration_s = 20.0", "duration_s = 20.005"),
  ["simulation.duration_s: the duration is not a multiple of dt"], 2),
 ("zero-dt", "A zero step.", sub("dt_s = 0.01", "dt_s = 0.0"),
  ["simulation.dt_s: the step dt_s must be positive: expected a number > 0, found 0"], 2),
 ("reversed-window", "A steady-state window that ends before it starts.", sub("windows = [[15.0, 20.0]]", "windows = [[18.0, 12.0]]"),
  ["simulation.windows[0]: a steady-state window must end after it starts"], 2),
 ("transition-overlap", "A smooth transition longer than its phase.",
  lambda t: t.replace('transition = { kind = "smooth", duration_s = 4.0 }', 'transition = { kind = "smooth", duration_s = 4.0 }\n\n[[phases]]\nstart_s = 12.0\ncentre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }\nshape = { kind = "polygon", radius = 3.0 }'),
  ["phases[1].transition.duration_s: the smooth transition runs into the next phase: expected at most 2 s (phases[2] starts at 12 s), found 4 s"], 2),
 ("centre-key-of-other-kind", "A line centre given a radius.", sub("velocity = [0.5, 0.0, 0.0] }\nshape = { kind = \"line\"", "velocity = [0.5, 0.0, 0.0], radius = 3.0 }\nshape = { kind = \"line\""),
  ["phases[0].centre.radius: key `radius` does not apply to a centre of kind `line`", "`radius` belongs to kind circle or helix"], 2),
 ("centre-missing-key", "A circle without its radius.", sub('centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }', 'centre = { kind = "circle", origin = [3.0, 0.0, 2.0], omega = 0.1 }'),
  ["{F}:{L:circle}:1: phases[0].centre.radius: missing required key `radius` for a centre of kind `circle`"], 2),
 ("centre-kind-missing", "Keys of a constant centre without `kind`.", sub('centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }', 'centre = { point = [3.0, 0.0, 2.0] }'),
  ["phases[0].centre.point: key `point` does not apply to a centre of kind `axes`", "add kind = \"constant\""], 2),
 ("waypoints-out-of-order", "Waypoint times that go backwards.", sub('centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }', 'centre = { kind = "waypoints", times_s = [0.0, 5.0, 4.0], points = [[3, 0, 2], [5, 0, 2], [6, 0, 2]] }'),
  ["phases[0].centre.times_s[2]: waypoint times are out of order: expected a time after 5 s, found 4 s"], 2),
 ("runaway-centre", "A polynomial centre that leaves any plausible range.", sub('centre = { kind = "line", start = [3.0, 0.0, 2.0], velocity = [0.5, 0.0, 0.0] }', 'centre = { x = { poly = [3.0, 0.0, 0.0, 0.0, 0.0, 1e6] } }'),
  ["phases[0].centre: the centre trajectory leaves the range skein can simulate"], 2),
 ("offset-count", "An explicit shape with two offsets for three agents.", sub('shape = { kind = "line", spacing = 3.0, direction = [1.0, 0.0, 0.0] }', 'shape = { kind = "offsets", offsets = [[0, 0, 0], [3, 0, 0]] }'),
  ["phases[0].shape.offsets: an explicit shape needs one offset per agent: expected 3 offsets, found 2 offsets"], 2),
 ("bad-shape-parameter", "A wedge half-angle outside (0, 90) degrees.", sub('shape = { kind = "line", spacing = 3.0, direction = [1.0, 0.0, 0.0] }', 'shape = { kind = "wedge", spacing = 3.0, half_angle_deg = 95.0 }'),
  ["phases[0].shape.half_angle_deg: shape parameter `half_angle_deg` must be in (0, 90)"], 2),
 ("braking-without-bound", "The braking-distance CBF needs accel_max.", sub("gamma = 2.0", 'cbf = "braking"\ngamma = 2.0'),
  ["{F}:{L:[safety]}:2: safety.accel_max: the braking-distance CBF needs an acceleration bound"], 2),
 ("duplicate-topology-name", "Two topologies with the same name.", sub('kind = "ring"\nname = "ring"', 'kind = "ring"\nname = "tree"'),
  ["topologies[1].name: topology name `tree` is already used by topologies[0]: expected a unique name"], 2),
 ("star-centre-out-of-range", "A star centred on agent 9.", sub('kind = "ring"\nname = "ring"', 'kind = "star"\nname = "ring"\ncentre = 9'),
  ["topologies[1].centre: star centre: agent 9 does not exist: expected an agent id in 1..=3"], 2),
 ("bad-name", "A name that would write outside out/.", sub('name = "base"', 'name = "../../etc"'),
  ["{F}:{L:name = }:8: name: the name must be usable as a folder name"], 2),
 ("share-out-of-range", "A decentralized share of 1.5.", sub("gamma = 2.0", 'mode = "decentralized"\nshare = 1.5\ngamma = 2.0'),
  ["safety.share: the responsibility share must lie strictly between 0 and 1: expected a number in (0, 1), found 1.5"], 2),
 ("ceiling-below-floor", "A ceiling below the floor.", sub("gamma = 2.0", 'altitude_min_m = 1.0\naltitude_max_m = 0.5\ngamma = 2.0'),
  ["safety.altitude_max_m: the ceiling must be above the floor"], 2),
 ("robust-negative", "A negative position-error bound in [safety.robust].", sub("safety_distance_m = 2.0\n", 'safety_distance_m = 2.0\n\n[safety.robust]\nposition_error_m = -0.1\n'),
  ["{F}:{L:position_error_m}:{C:-0.1}: safety.robust.position_error_m: the position-error bound β_p (m) must not be negative: expected a number ≥ 0, found -0.1"], 2),
 ("robust-with-braking", "A robust margin with the braking-distance barrier, which has none.", sub("gamma = 2.0\nsafety_distance_m = 2.0\n", 'cbf = "braking"\naccel_max = 4.0\ngamma = 2.0\nsafety_distance_m = 2.0\n\n[safety.robust]\ndisturbance_mps2 = 0.5\n'),
  ["{F}:{L:[safety.robust]}:9: safety.robust: the robust margin applies to the second-order barrier"], 2),
 ("robust-unknown-key", "A misspelt key in [safety.robust].", sub("safety_distance_m = 2.0\n", 'safety_distance_m = 2.0\n\n[safety.robust]\nvelocity_error_mp = 0.1\n'),
  ["{F}:{L:velocity_error_mp}:1: safety.robust.velocity_error_mp: unknown key `velocity_error_mp`"], 2),
 ("invalid-toml", "A file cut off in the middle of an array.", lambda t: t[:t.index("[2, 3]]") + 4],
  ["{F}:{L:edges = [[1, 2], [2,}:22: invalid TOML: invalid array"], 2),
 ("duplicate-key", "A key given twice.", sub("k1 = 1.0", "k1 = 1.0\nk1 = 2.0"),
  ["invalid TOML: duplicate key `k1`"], 2),
 ("deep-nesting", "Arrays nested beyond TOML's recursion limit.", lambda t: t + "junk = " + "[" * 300 + "]" * 300 + "\n",
  ["invalid TOML: recursion limit exceeded"], 2),
 ("hard-switch-warning", "A hard switch is valid but flagged: the reference jumps.", sub('transition = { kind = "smooth", duration_s = 4.0 }\n', ''),
  ["warning: {F}:{L2:[[phases]]}:1: phases[1].transition: hard formation switch: the reference jumps by 6.000 m in position", "ok — `base`"], 0),
 ("unused-topology", "A topology the switching signal never uses is a warning.", sub('cycle = ["tree", "ring"]', 'cycle = ["tree"]'),
  ["warning: {F}:{L2:[[topologies]]}:1: topologies[1]: topology `ring` is never used by the switching signal"], 0),
]
out_dir = os.path.dirname(os.path.abspath(__file__))
for f in os.listdir(out_dir):
    if f.endswith(".toml"): os.remove(os.path.join(out_dir, f))
for name, desc, tf, frags, status in cases:
    body = tf(BASE)
    header_n = 1 + len(frags) + 1 + 1  # desc, expects, status, blank
    lines = body.split("\n")
    def line_of(needle, nth=1):
        k = 0
        for i, l in enumerate(lines):
            if needle in l:
                k += 1
                if k == nth: return i + 1 + header_n
        raise Exception(f"{name}: {needle} not found")
    def col_of(needle):
        for l in lines:
            if needle in l: return l.index(needle) + 1
        raise Exception(needle)
    fn = name + ".toml"
    res = []
    for fr in frags:
        fr = fr.replace("{F}", fn)
        fr = re.sub(r"\{L:([^}]*)\}", lambda m: str(line_of(m.group(1))), fr)
        fr = re.sub(r"\{L2:([^}]*)\}", lambda m: str(line_of(m.group(1), 2)), fr)
        fr = re.sub(r"\{C:([^}]*)\}", lambda m: str(col_of(m.group(1))), fr)
        res.append(fr)
    hdr = [f"# {desc}"] + [f"# expect: {r}" for r in res] + [f"# expect-status: {status}", ""]
    assert len(hdr) == header_n
    text = "\n".join(hdr) + "\n" + body if body else "\n".join(hdr) + "\n"
    if name == "empty-file":
        text = "\n".join(hdr) + "\n"
    open(os.path.join(out_dir, fn), "w").write(text)
print(len(cases), "cases")
