"""Tunables of guidance (the [guide] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass, field

from hal.schema import setting
from robotapp.guidance.yielding import YieldParams


@dataclass(frozen=True)
class GuideConfig:
    max_speed_mps: float = setting(1.2, gt=0, le=2.5, doc="top guiding speed")
    min_speed_mps: float = setting(0.2, ge=0, doc="slowest guiding speed while moving")
    start_speed_mps: float = setting(0.6, gt=0, doc="pace at start, before the cane says otherwise")
    max_accel_mps2: float = setting(0.6, gt=0, doc="linear acceleration limit")
    max_decel_mps2: float = setting(1.5, gt=0, doc="braking limit (stops use the larger)")
    max_omega_rps: float = setting(1.2, gt=0, doc="turn rate limit")
    max_alpha_rps2: float = setting(3.0, gt=0, doc="angular acceleration limit")
    flow_method: str = setting("seed", doc="the flow source of perception: seed | corners | lk")
    autostart: bool = setting(False, doc="start guiding without waiting for 'go'")
    mode: str = setting("free", doc="guidance mode at start: free | corridor")
    # pace from the cane (seed 000 section 1)
    pace_rate_mps2: float = setting(0.5, gt=0, doc="pace change per second while a limit switch is closed")
    ramp_lag_s: float = setting(0.2, ge=0, doc="while ramping up, the measured speed may trail the command by the acceleration over this long (the motors' lag)")
    pace_step_mps: float = setting(0.1, gt=0, doc="pace change of a spoken 'faster' or 'slower'")
    # free roving (seed 000 section 3.2)
    sections: int = setting(7, ge=3, le=31, doc="sections of the safety histogram, one avoidance angle each")
    score_alpha: float = setting(0.5, gt=0, le=1, doc="temporal filter of the section sums (1: none)")
    switch_margin: float = setting(0.08, ge=0, doc="a new section must beat the current one by this share")
    goal_weight: float = setting(0.6, ge=0, doc="preference for the goal heading, per radian off it")
    steer_cost: float = setting(0.06, ge=0, doc="score cost of changing the heading by two grid steps or more")
    goal_relax_s: float = setting(4.0, gt=0, doc="the goal heading follows the robot's heading with this time constant")
    goal_hold: bool = setting(False, doc="... only while its own way is blocked, and back to what it was once the block has passed "
                              "(Guidance._relax_goal; opt-in: README, session 19)")
    goal_hold_clear_m: float = setting(3.0, gt=0, doc="... blocked: an obstacle nearer than this along it (at most lookahead_m), or its floor not seen free")
    goal_restore_max_deg: float = setting(30.0, ge=0, le=90, doc="a goal relaxed by no more than this returns to what it was when that way is open again")
    goal_restore_within_m: float = setting(4.0, ge=0, doc="... within this walk from where the relaxed goal's way opened")
    aside_rejoin_m: float = setting(3.0, gt=0, doc="after a step aside the robot returns to the line it walked, aiming at it this far ahead")
    aside_rejoin_tolerance_m: float = setting(0.2, gt=0, doc="... until it is this near the line")
    aside_rejoin_max_m: float = setting(20.0, gt=0, doc="... or has walked this far along it (the way there is blocked: walk on from where it is)")
    clearance_margin_m: float = setting(0.12, ge=0, doc="space kept beside the footprint")
    tight_margin_m: float = setting(0.05, ge=0, doc="... and where no way has that, the least kept while passing slowly (a doorway)")
    tight_speed_mps: float = setting(0.35, gt=0, doc="top speed along a way that has only the tight margin")
    tight_penalty: float = setting(0.15, ge=0, doc="score handicap of a way that has only the tight margin")
    heading_step_deg: float = setting(2.5, gt=0, le=10, doc="avoidance angles are searched this finely")
    stop_distance_m: float = setting(0.3, gt=0, doc="clearance ahead of the front below which the robot stops")
    creep_room_m: float = setting(0.05, ge=0, doc="room beyond the stop distance the robot still creeps into at min speed")
    unblock_room_m: float = setting(0.5, ge=0, doc="once blocked, it creeps again where this much more room than that is "
                                    "free of obstacles (a look on the spot learns no depth: flow needs the robot to move)")
    block_say_s: float = setting(0.1, ge=0, doc="no safe way: the robot brakes at once, and says so and buzzes once the "
                                 "block has held this long (a block of a tick or two is no stop)")
    creep_every_cell: bool = setting(False, doc="creeping (no way comfortably clear), choose the way and sweep the body "
                                     "with every remembered cell, the ones seen once too (opt-in: see the README)")
    comfort_decel_mps2: float = setting(0.8, gt=0, doc="braking the speed limit from the floor seen free assumes")
    slow_ttc_s: float = setting(1.5, gt=0, doc="slow so that the time to reach the stop distance is at least this")
    lookahead_m: float = setting(3.0, gt=0, doc="clearance looked for along a heading")
    blind_min_vectors: int = setting(8, ge=0, doc="fewer flow vectors than this in the middle of the view: the way ahead is unseen")
    free_gap_m: float = setting(0.35, gt=0, doc="floor seen free ends at the first stretch this long with no floor seen across the path")
    free_blind_m: float = setting(0.4, ge=0, doc="... counted from this far beyond the front (below the camera's view)")
    free_edge_shift_m: float = setting(0.075, ge=0, doc="the lanes beside the body's edges lie this much farther out: "
                                       "a floor memory cell cut by a bare wall's base has its floor points' mean up to "
                                       "half a cell (perception confirm_cell_m) inside the wall")
    free_lanes: int = setting(3, ge=1, le=9, doc="lanes side by side, each seen free no farther than its farthest floor point")
    look_min_vectors: int = setting(4, ge=1, doc="flow vectors toward a heading that make it seen (texture to learn depth from)")
    free_beyond_m: float = setting(0.3, ge=0, doc="a path counts as clear this far beyond where its floor was last seen")
    unknown_clearance_m: float = setting(1.0, gt=0, doc="a heading no vector looked along scores as clear this far")
    heading_gain_per_s: float = setting(2.5, gt=0, doc="turn rate per radian of heading error")
    announce_lead_s: float = setting(0.4, ge=0, doc="a turn is announced this long before it starts")
    announce_min_deg: float = setting(20.0, ge=0, doc="turns smaller than this are not announced")
    obstacle_warn_prox: float = setting(0.9, ge=0, le=1, doc="obstacle map level that makes the robot say 'obstacle on your left'")
    blocked_turn_deg: float = setting(45.0, gt=0, doc="when no way is safe, turn this much toward the more open side")
    look_max_off_goal_deg: float = setting(100.0, gt=0, doc="when blocked, turn to look back toward the goal once this far off it")
    look_keep_s: float = setting(6.0, ge=0, doc="looks turn the same way as the last one for this long")
    blocked_wait_s: float = setting(0.5, ge=0, doc="wait this long stopped before turning to look")
    sweep_horizon_s: float = setting(0.5, gt=0, le=3, doc="a turn is checked against the obstacle memory this far ahead")
    sweep_min_turn_deg: float = setting(20.0, gt=0, doc="... and a slow turn at least this far round")
    sweep_margin_m: float = setting(0.03, ge=0, doc="space the swept body keeps from a remembered obstacle")
    turn_rate_rps: float = setting(0.8, gt=0, doc="turn rate of a turn on the spot")
    # boxed in: neither the walk nor a turn on the spot either way is clear (a corner)
    back_wait_s: float = setting(2.0, ge=0, doc="boxed in this long: announce backing up")
    back_lead_s: float = setting(1.5, ge=0, doc="... and back up this long after the announcement (the user steps back)")
    back_speed_mps: float = setting(0.1, gt=0, le=0.3, doc="backing-up speed")
    back_spare_m: float = setting(0.04, ge=0, le=0.2, doc="... and this much more once a quarter turn has room")
    back_max_m: float = setting(0.3, gt=0, le=1.0, doc="back up at most this far, then ask the user for help")
    wiggle_flips: int = setting(4, ge=2, doc="looks turned back this often within wiggle_span_deg: boxed in, whatever turned them")
    wiggle_span_deg: float = setting(20.0, gt=0, doc="... the heading span of those looks")
    wiggle_hold_s: float = setting(12.0, gt=0, doc="looks turned back at the same two bounds (within half wiggle_span_deg) this long in one blocked spell: boxed in too, however wide the bounds (passers-by have gone by then)")
    back_remind_s: float = setting(15.0, gt=0, doc="while boxed in and backed up as far as allowed, ask again this often")
    # corridor mode (seed 002 section 4.2)
    grid_rows: int = setting(1, ge=1, le=5, doc="rows of the TTT grid")
    grid_cols: int = setting(3, ge=3, le=9, doc="columns of the TTT grid (outer ones balance, the middle watches)")
    ttt_threshold_s: float = setting(6.0, gt=0, doc="TTT above this is ignored (far away)")
    balance_gain: float = setting(0.6, ge=0, doc="turn rate per unit of eq. 15's control (1/s difference)")
    wall_ttt_s: float = setting(2.5, gt=0, doc="middle-column TTT below this is a wall ahead")
    ttt_alpha: float = setting(0.4, gt=0, le=1, doc="temporal filter of the column TTTs")
    # giving way to people (issue 6; [guide.yielding], [guide.yielding.aside])
    yielding: YieldParams = field(default_factory=YieldParams)

    def __post_init__(self):
        if self.flow_method not in ("seed", "corners", "lk"):
            raise ValueError(f"flow_method: expected one of seed, corners, lk, got {self.flow_method!r}")
        if self.mode not in ("free", "corridor"):
            raise ValueError(f"mode: expected free or corridor, got {self.mode!r}")
        if self.min_speed_mps > self.max_speed_mps:
            raise ValueError("min_speed_mps must not exceed max_speed_mps")
        if not self.min_speed_mps <= self.start_speed_mps <= self.max_speed_mps:
            raise ValueError("start_speed_mps must lie between min_speed_mps and max_speed_mps")
