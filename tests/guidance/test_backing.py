"""Boxed in (a corner: neither the walk nor a turn on the spot either way is clear), the
robot announces, backs up slowly until it can turn, or asks for help; never blindly."""
import math

import numpy as np
import pytest

from hal.interfaces import CaneSample
from robotapp.guidance.core import Guidance
from tests.guidance.test_guidance import DRIVE, GC, MS, Ear, percept

DT_NS = 33 * MS


def corner(side_from_x_m):
    """A wall 0.30 m ahead of the axle (7.5 cm from the body's front) and one 0.25 m to the
    left of it (5 cm from the body's side) from x = side_from_x_m to the front wall."""
    ahead = [(0.30, y) for y in np.linspace(-1.0, 0.25, 60)]
    left = [(x, 0.25) for x in np.arange(side_from_x_m, 0.30, 0.03)]
    return np.array(ahead + left)


def drive(g, world_pts, seconds, lower=False, start_xy=(0.0, 0.0), settled=True, upper=None, gone_s=None):
    """Steps guidance with the pose following its own commands; the points in the robot frame,
    all of them settled (seen long enough to stay put) or none. upper(t_s): the cane's upper
    switch (the user holding the handle out: a pull), default never. gone_s: the points are
    gone from then on (people who walked past)."""
    x, y = start_xy
    yaw = 0.0
    log = []
    cane = CaneSample(0, 0, False, lower, True)
    for k in range(int(seconds * 1e9 / DT_NS)):
        if upper is not None:
            cane = CaneSample(0, 0, upper(k * DT_NS / 1e9), lower, True)
        c, s = math.cos(yaw), math.sin(yaw)
        d = (world_pts if gone_s is None or k * DT_NS / 1e9 < gone_s else world_pts[:0]) - (x, y)
        rel = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)
        p = percept(rel)
        p.settled_points = rel if settled else np.zeros((0, 2))
        dec = g.step(k * DT_NS, p, (x, y, yaw), cane, 0.0)
        log.append((k * DT_NS / 1e9, x, yaw, dec))
        x += dec.v_mps * c * DT_NS / 1e9
        y += dec.v_mps * s * DT_NS / 1e9
        yaw += dec.omega_rps * DT_NS / 1e9
    return log


def test_a_jamb_beside_the_front_backs_up_until_it_can_turn():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    log = drive(g, corner(0.0), 12.0)
    back = [t for t, _, _, d in log if d.v_mps < 0]
    assert back, "never backed up"
    said_at = next(t for t, _, _, d in log if d.reason.startswith("boxed in"))
    assert "boxed in. backing up, step back" in ear.said and "turn" in ear.buzz
    # announced, then the lead: it backs no sooner than back_lead_s after the announcement
    assert back[0] >= said_at + GC.back_lead_s - 0.05
    assert all(d.v_mps >= -GC.back_speed_mps - 1e-9 for _, _, _, d in log)
    x_min = min(x for _, x, _, _ in log)
    assert -GC.back_max_m - 0.01 <= x_min < -0.05
    # and then turns on the spot to look (no longer boxed), without asking for help
    last_back = back[-1]
    assert any(abs(d.omega_rps) > 0.1 and d.v_mps == 0.0 for t, _, _, d in log if t > last_back)
    assert "boxed in. please pull me back a step" not in ear.said


def test_a_wall_alongside_backs_up_at_most_back_max_and_asks_for_help():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    log = drive(g, corner(-2.0), 20.0)
    x_min = min(x for _, x, _, _ in log)
    assert -GC.back_max_m - 0.01 <= x_min <= -GC.back_max_m + 0.05
    assert "boxed in. please pull me back a step" in ear.said and "stop" in ear.buzz
    t_end, _, _, d = log[-1]
    assert d.v_mps == 0.0 and d.omega_rps == 0.0 and d.reason.startswith("boxed in: waiting for help")


def test_it_does_not_back_into_a_user_who_pushes_the_handle():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    log = drive(g, corner(-2.0), 8.0, lower=True)
    assert all(d.v_mps >= 0.0 for _, _, _, d in log)
    assert "boxed in. please pull me back a step" in ear.said


def test_it_does_not_back_into_what_it_remembers_behind():
    pts = np.concatenate([corner(-2.0), [(-0.27, y) for y in np.linspace(-0.3, 0.3, 20)]])
    ear = Ear()
    log = drive(Guidance(GC, DRIVE, (320, 240), ear), pts, 8.0)
    assert min(x for _, x, _, _ in log) > -0.03
    assert "boxed in. please pull me back a step" in ear.said


ASK = "boxed in. please pull me back a step"


def _pull_when_asked(ear, pull_s):
    """A user who, asked for help, holds the handle out (the upper switch) for pull_s."""
    asked = {}

    def upper(t_s):
        if "t" not in asked and ASK in ear.said:
            asked["t"] = t_s
        return "t" in asked and t_s - asked["t"] < pull_s
    return upper, asked


def test_asked_for_help_it_follows_the_users_pull_then_looks_anew():
    ear = Ear()
    upper, asked = _pull_when_asked(ear, 2.0)
    log = drive(Guidance(GC, DRIVE, (320, 240), ear), corner(-2.0), 16.0, upper=upper)
    t_ask = asked["t"]
    x_ask = next(x for t, x, _, _ in log if t >= t_ask)
    pulled = [(t, x, d) for t, x, _, d in log if d.reason.startswith("pulled back")]
    assert pulled and "following you back" in ear.said
    # slowly (the acceleration limit ramps it to back_speed_mps), straight back
    assert all(-GC.back_speed_mps - 1e-9 <= d.v_mps < 0.0 and d.omega_rps == 0.0 for _, _, d in pulled)
    assert sum(d.v_mps == -GC.back_speed_mps for _, _, d in pulled) > len(pulled) / 2
    assert t_ask <= pulled[0][0] < t_ask + 0.1 and pulled[-1][0] < t_ask + 2.0 + 0.1   # only while pulled
    x_after = min(x for _, x, _ in pulled)
    assert x_ask - GC.back_max_m - 0.01 <= x_after < x_ask - 0.1                      # at most back_max_m
    # and then it is guidance's again: it does not stand there waiting for help
    later = [d.reason for t, _, _, d in log if t > pulled[-1][0] + 0.1]
    assert later and not all(r.startswith("boxed in: waiting for help") for r in later)


@pytest.mark.parametrize("settled", [True, False])
def test_a_pull_stops_only_for_what_stays_put_behind(settled):
    # a wall remembered just behind: seen long (settled) it holds the robot, passing views do not
    pts = np.concatenate([corner(-2.0), [(-0.27, y) for y in np.linspace(-0.3, 0.3, 20)]])
    ear = Ear()
    upper, asked = _pull_when_asked(ear, 2.0)
    log = drive(Guidance(GC, DRIVE, (320, 240), ear), pts, 10.0, settled=settled, upper=upper)
    assert asked
    moved_back = min(x for _, x, _, _ in log) < -0.1
    assert moved_back != settled


# The soak's traps (robot frame, at the pose where it stood): what it remembered beside the
# body's corners let it swing only 40 degrees, no way in that fan was safe, and it looked left,
# right, left for ever. Session 4, 430 s: along a bare wall after a bump (the contacts of the
# front edge and a corner); 623 s: in the hall's north-east corner, facing the north wall.
HEMMED = {"contacts": np.array([[-0.964, -0.083], [0.421, -0.011], [0.371, -0.098], [0.297, -0.228],
                                [0.235, -0.336], [0.097, 0.287], [-0.097, -0.287]]),
          "corner": np.array([[0.424, 0.319], [0.642, -0.135], [0.63, -0.206], [0.111, -0.288]])}


@pytest.mark.parametrize("case", sorted(HEMMED))
def test_looks_hemmed_in_between_walls_back_up_then_walk_on(case):
    """Twice turned back by the sweep, by what stays put, is boxed in: it backs up."""
    ear = Ear()
    log = drive(Guidance(GC, DRIVE, (320, 240), ear), HEMMED[case], 20.0)
    back = [t for t, _, _, d in log if d.v_mps < 0]
    assert back, "never backed up"
    said = ear.said
    assert "boxed in. backing up, step back" in said and "boxed in. please pull me back a step" not in said
    assert said[:said.index("boxed in. backing up, step back")].count("turning left to look") <= 2
    walked = [(t, x) for t, x, _, d in log if t > back[-1] and d.v_mps > 0]
    assert walked and walked[-1][1] - walked[0][1] > 1.0, "did not walk on after backing up"


# soak-hall, 937 s (on 3a6578c): what it remembered round the body (robot frame), none of it
# seen long enough to be settled; its looks were turned back every half second within 7
# degrees of heading, for ever
WIGGLE = np.array([[0.453, 0.155], [-0.739, -0.523], [-0.442, -0.521], [-0.746, -0.596], [-0.591, -0.55],
                   [-0.349, -0.383], [-0.216, -0.371], [0.089, -0.289], [-0.612, -0.5], [-0.457, -0.429],
                   [-0.117, -0.449], [-0.07, -0.27], [0.506, -0.227], [0.606, -0.272], [0.707, -0.241]])


def test_looks_turned_back_within_a_few_degrees_back_up_whatever_turned_them():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    g.goal_heading_rad = -1.058               # as it was: the way on lay 61 degrees right
    log = drive(g, WIGGLE, 25.0, settled=False)
    said = ear.said
    assert "boxed in. backing up, step back" in said
    i = said.index("boxed in. backing up, step back")
    assert said[:i].count("turning left to look") + said[:i].count("turning right to look") <= GC.wiggle_flips + 1
    assert min(x for _, x, _, _ in log) < -0.1
    assert sum(d.reason == "free" for _, _, _, d in log) > 100     # and then it walks on


# soak-hall, 1659.8 s (on 86064a7): what it remembered round the body (robot frame, none of it
# settled) in the hall's north-west corner; its looks swung 41 degrees left and right between
# the same two bounds, every 1.7 s, for ever
SWING = np.array([[0.634, 0.616], [0.439, 0.482], [0.58, 0.522], [0.34, -0.001], [0.39, -0.155], [0.694, 0.034],
                  [0.618, 0.325], [0.585, 0.574], [0.723, 0.121], [0.723, -0.114], [0.66, 0.185], [0.67, 0.328]])


def test_looks_turned_back_at_the_same_two_bounds_for_long_back_up_however_wide_the_bounds():
    ear = Ear()
    g = Guidance(GC, DRIVE, (320, 240), ear)
    g.goal_heading_rad = 0.31                 # as it was: the way on lay 18 degrees left
    log = drive(g, SWING, 30.0, settled=False)
    said = ear.said
    assert "boxed in. backing up, step back" in said
    t_boxed = next(t for t, _, _, d in log if "boxed in" in d.reason)
    # not before a passer-by would have gone, not much after
    assert GC.wiggle_hold_s <= t_boxed <= GC.wiggle_hold_s + 6.0
    assert any(d.v_mps < 0 for t, _, _, d in log if t > t_boxed), "never backed up"
    assert sum(d.reason == "free" and d.v_mps > 0 for _, _, _, d in log) > 100     # and then it walks on


def test_people_passing_beside_it_do_not_hem_it_in():
    """crossing: the same looks turned back by people walking past (their cells seen a few
    frames only, none settled) are no reason to back up into the user: it waits and looks,
    and walks on once they have gone (a little before wiggle_hold_s here)."""
    ear = Ear()
    gone_s = GC.wiggle_hold_s - 1.0
    log = drive(Guidance(GC, DRIVE, (320, 240), ear), HEMMED["contacts"], 20.0, settled=False, gone_s=gone_s)
    assert all(d.v_mps >= 0.0 for _, _, _, d in log)
    assert not any("boxed in" in text for text in ear.said)
    assert sum(abs(d.omega_rps) > 0.1 for t, _, _, d in log if t < gone_s) > 30, "it stopped looking"
    assert sum(d.reason == "free" and d.v_mps > 0 for t, _, _, d in log if t > gone_s) > 100, "it did not walk on"


def test_a_way_the_sweep_vetoes_for_a_while_makes_it_look_the_way_the_sweep_allows(monkeypatch):
    """soak-hall, 221 s: the safe way lay 27 degrees left, but a left turn swung the body's
    front corner into a wall and the walk ahead was held too; the right turn was clear. It
    stood for ever saying "no safe way". A veto that lasts blocked_wait_s is a block: it looks."""
    from robotapp.guidance.free import Choice
    pts = np.array([(0.15, 0.26), (0.30, 0.0)])        # beside the front-left corner; just ahead
    g = Guidance(GC, DRIVE, (320, 240), Ear())
    assert g.sweep.hits(pts, 0.0, 0.8) and not g.sweep.hits(pts, 0.0, -0.8)
    monkeypatch.setattr(g.free, "choose", lambda *a: Choice(0.47, 2.0, True, False, None))
    log = drive(g, pts, 4.0)
    assert any("turn held" in d.reason for _, _, _, d in log[:10])
    right = [t for t, _, _, d in log if d.omega_rps < -0.1]
    assert right and right[0] < 1.0 + GC.blocked_wait_s * 2, "it never looked the way it could turn"
    assert "turning right to look" in g.interaction.said


def test_after_a_stall_while_turning_on_the_spot_it_turns_back_then_backs_the_way_it_came():
    """soak-hall, 591 s: in a corner it had walked into heading north, it turned on the spot
    to look, stalled a corner on the wall, and on go backed straight back from the turned
    heading, into the bare wall behind it that it had never seen. The way it walked in is
    known free: it turns back to that heading first, then backs off."""
    g = Guidance(GC, DRIVE, (320, 240), Ear())
    cane = CaneSample(0, 0, False, False, True)
    empty = percept([])
    t = 0
    for _ in range(10):                                  # walking in along heading 0
        g.step(t, empty, (0.0, 0.0, 0.0), cane, 0.5)
        t += DT_NS
    yaw = math.radians(50)                               # ... then turned 50 degrees on the spot and stalled
    g.hold()                                             # the fault stopped it
    g.back_off(yaw)
    x = y = 0.0
    log, xy = [], []
    for _ in range(int(8e9 / DT_NS)):
        d = g.step(t, empty, (x, y, yaw), cane, abs(log[-1].v_mps) if log else 0.0)
        log.append(d)
        xy.append((x, y))
        x += d.v_mps * math.cos(yaw) * DT_NS / 1e9
        y += d.v_mps * math.sin(yaw) * DT_NS / 1e9
        yaw += d.omega_rps * DT_NS / 1e9
        t += DT_NS
    first_back = next(i for i, d in enumerate(log) if d.v_mps < 0)
    assert all(d.omega_rps <= 0.0 and d.v_mps == 0.0 for d in log[:first_back])   # turned back right first
    assert any(d.omega_rps < -0.1 for d in log[:first_back])
    bx, by = min(xy)                                      # backed off along heading ~0: the way it came
    assert bx <= -(GC.back_max_m - 0.02) and abs(by) < 0.1, (bx, by)
    said = g.interaction.said
    assert said.index("turning back, then backing up") < said.index("backing up, step back")
    assert "turn" in g.interaction.buzz


def test_after_a_bump_the_contact_is_remembered_and_go_backs_off_before_turning_round():
    """soak-hall, 367 s: the robot walked into a bare wall; on go it turned round on the spot,
    swung its corner into the same wall (a wheel stall), and so on at every go. What it
    touched is now an obstacle in its memory, and on go it backs off back_max_m (announced,
    after the lead) before it turns round: a wall goes on beyond the points it touched."""
    from tests.guidance.bumped import bumped_mock_app
    app, hal, t0 = bumped_mock_app()
    seen = {}

    def at_tick_60(robot):                 # just after the bump
        if robot.ticks == 60:
            seen["mem"] = robot.perception.memory.points_robot(robot.perception.pose_now(robot.now_ns))
    app.after_tick.append(at_tick_60)
    app.run(240, close_hal=False)          # the second go at 2.5 s, the 1.5 s lead, 3 s of backing
    robot = app.robot
    assert any(e["kind"] == "safety" and "bump" in e["causes"] for e in robot.events)
    mem = seen["mem"]
    front = DRIVE.footprint_length_m / 2
    touched = mem[(mem[:, 0] > front) & (mem[:, 0] < front + 0.1) & (np.abs(mem[:, 1]) < DRIVE.footprint_width_m / 2)]
    assert len(touched) >= 2, mem
    said = hal.speech_out.texts() + [m.text for m in robot.interaction._queue]
    assert "backing up, step back" in said
    back = [(t, c) for t, c in hal.drive.commands if c[0] < 0 and c[1] < 0]
    assert back and all(t > t0 + (2500 + 1000 * GC.back_lead_s) * MS for t, _ in back)
    # it backs the whole back_max_m at back_speed_mps (the mock's wheels follow their commands)
    backing_s = (back[-1][0] - back[0][0]) / 1e9
    assert backing_s >= 0.9 * GC.back_max_m / GC.back_speed_mps, backing_s
    # then the turn round on the spot (the mock's gyro does not turn with the wheels: it ends there)
    t_back = back[-1][0]
    assert any(t > t_back and c[0] * c[1] < 0 for t, c in hal.drive.commands)
    hal.close()


def test_a_turn_that_gets_room_just_before_back_max_ends_the_backing_without_asking():
    """The spare distance beyond the point where a quarter turn has room is cut short by
    back_max_m: the turn has room, so the robot turns instead of asking for help."""
    from robotapp.guidance.backing import BackingUp
    b = BackingUp(GC)
    t, x, step = 0, 0.0, None
    clear_from_m = GC.back_max_m - GC.back_spare_m / 2
    for _ in range(400):
        step = b.step(t, True, (x, 0.0), True, False, turn_clear=-x >= clear_from_m)
        if step is None and x < 0:
            break                                  # backed up, and done
        assert step is None or step.say != "boxed in. please pull me back a step"
        x += (step.v_mps if step else 0.0) * DT_NS / 1e9
        t += DT_NS
    assert step is None and -x >= GC.back_max_m - 1e-3 and not b.backing
