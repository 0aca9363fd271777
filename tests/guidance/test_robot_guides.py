"""The robot on the mock board: perception runs on every new frame, guidance drives only
while the supervisor allows it."""
from tests.guidance.bumped import MS, bumped_mock_app, mock_app


def test_mock_robot_guides_after_go_and_stops_on_grip_release():
    app, hal, t0 = mock_app()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.cane.set_state(t0 + 4000 * MS, grip=False)
    app.run(180, close_hal=False)
    robot = app.robot
    assert robot.last_percept is not None and robot.last_percept.frame_seq > 100
    moving = [(t, c) for t, c in hal.drive.commands if c != (0.0, 0.0)]
    assert moving and all(t0 + 100 * MS <= t for t, _ in moving)       # not before "go"
    late = [c for t, c in hal.drive.commands if t > t0 + 4600 * MS]
    assert late and all(c == (0.0, 0.0) for c in late)
    hal.close()


def test_after_a_bump_go_turns_the_robot_around_before_it_walks_on():
    """A contact it did not see coming (a bare wall, glass): when the user says go, walking
    straight on would hit it again, so the robot turns back the way it came, and says so."""
    import math
    app, hal, t0 = bumped_mock_app()
    app.run(77, close_hal=False)          # to just after the second go (2.53 s)
    robot = app.robot
    events = [(e["kind"], e.get("causes")) for e in robot.events]
    assert any(k == "cleared" and "bump" in c for k, c in events), events
    # the mock's gyro does not turn with the wheels, so the test stops at the decision: a
    # turn on the spot, half a circle from where it faces
    g = robot.guidance
    heading = robot.perception.pose_now(robot.now_ns)[2]
    assert g._spin and abs(abs(math.remainder(g.goal_heading_rad - heading, 2 * math.pi)) - math.pi) < 0.2
    assert "turning around" in [m.text for m in robot.interaction._queue] + hal.speech_out.texts()
    hal.close()



def test_a_stall_while_turning_on_the_spot_backs_off_on_go_and_keeps_the_turns_goal():
    """soak-hall, 423 s: the corner stalled on a wall while the robot turned round after a
    bump; on go it turned round again, which faced it back at the wall it had walked into.
    Go after a stall on the spot backs off first and keeps the turn's goal; go after a
    bump while walking backs off and turns round."""
    import math

    from robotapp.interaction.commands import Command
    from robotapp.robot import MotionCommand
    from robotapp.safety import Assessment, Cause, Verdict
    for v_mps, omega_rps, turns_round in ((0.0, 0.8, False), (0.5, 0.0, True), (-0.1, 0.0, False)):
        app, hal, t0 = mock_app()
        hal.speech_in.say(t0 + 100 * MS, "go")
        app.run(10, close_hal=False)
        robot = app.robot
        g = robot.guidance
        goal = g.goal_heading_rad
        robot.command = MotionCommand(v_mps, omega_rps)          # what it did when it touched
        robot.guard(Assessment(Verdict.FAULT, 0.0, [Cause("wheel-stall", "a wheel is blocked", Verdict.FAULT)], True))
        robot.supervisor.user_said_go = lambda: ["wheel-stall"]
        robot.handle_commands([Command("go", "go", 0.95)])
        turned = abs(math.remainder(g.goal_heading_rad - goal, 2 * math.pi))
        assert (abs(turned - math.pi) < 1e-6) if turns_round else turned < 1e-6, (v_mps, turned)
        assert robot._back_off_pending == (v_mps > -0.02), v_mps
        robot.supervisor.user_said_go = lambda: []
        app.run(13, close_hal=False)           # three ticks more (the loop counts from the start)
        assert g.backing.requested == (v_mps > -0.02)
        hal.close()
