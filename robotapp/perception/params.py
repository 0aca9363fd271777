"""Tunables of perception (the [perception] table of a board file)."""
from __future__ import annotations

from dataclasses import dataclass, field

from hal.schema import setting
from robotapp.perception.looming import LoomingParams
from robotapp.perception.moving import MovingParams


@dataclass(frozen=True)
class PerceptionConfig:
    # egomotion (seed 001 section 5.2: complementary filter with an integral gain)
    cf_kp_per_s: float = setting(0.5, ge=0, doc="complementary filter proportional gain")
    cf_ki_per_s2: float = setting(0.05, ge=0, doc="complementary filter integral gain (gyro bias)")
    # trackers
    max_points: int = setting(300, ge=8, le=5000, doc="flow vectors wanted per frame")
    track_frames: int = setting(3, ge=1, le=5, doc="frames a corners/lk vector spans (seed 001: 1 to 5)")
    replenish_fraction: float = setting(0.8, gt=0, le=1, doc="detect new keypoints below this share of max_points")
    edge_margin_px: int = setting(8, ge=0, doc="keypoints this close to the border are dropped")
    min_spacing_px: int = setting(7, ge=1, doc="least distance between keypoints")
    lk_detector: str = setting("gridfast", doc="lk keypoints: fast | gridfast | orb")
    fast_threshold: int = setting(12, ge=1, le=255)
    grid_cells: int = setting(8, ge=1, le=64, doc="grid-FAST: cells per side")
    lk_window_px: int = setting(15, ge=5, le=61)
    lk_levels: int = setting(2, ge=0, le=6)
    fb_max_px: float = setting(0.7, gt=0, doc="forward-backward check: largest round-trip error")
    max_displacement_px: float = setting(40.0, gt=0, doc="a vector longer than this is a bad match")
    corner_quality: float = setting(0.01, gt=0, lt=1, doc="good features to track: quality level")
    template_px: int = setting(4, ge=1, le=15, doc="corners: NCC template half-size")
    search_px: int = setting(6, ge=1, le=30, doc="corners: search window half-size around the prediction")
    ncc_min: float = setting(0.85, ge=0, lt=1, doc="corners: least normalised cross-correlation of a match")
    seed_search_radius: int = setting(3, ge=1, le=8)
    seed_patch_radius: int = setting(1, ge=1, le=4)
    seed_levels: int = setting(3, ge=1, le=5)
    seed_min_gradient: int = setting(12, ge=0)
    seed_fb_check: bool = setting(True, doc="seed: forward-backward check of every match (twice the flow time)")
    seed_short_gap_px: int = setting(0, ge=0, doc="seed: one-frame vectors where a grid cell this wide (16 px) has "
                                     "no longer one (a near thing moves beyond the core's reach); 0: off (README)")
    seed_max_rotation_px: float = setting(12.0, gt=0, doc="seed: a vector spans fewer frames when the rotation would move it more")
    # FOE (robust least squares with the egomotion prediction as a prior)
    foe_min_vectors: int = setting(20, ge=3, doc="fewer translational vectors: use the predicted FOE")
    foe_min_spread: float = setting(0.05, ge=0, le=0.5, doc="least direction spread (eigenvalue share)")
    foe_min_inliers: float = setting(0.5, ge=0, le=1, doc="least inlier share of a measured FOE")
    foe_gate_px: float = setting(40.0, gt=0, doc="a measured FOE this far from the prediction is rejected")
    foe_prior_px: float = setting(4.0, gt=0, doc="uncertainty of the FOE predicted from egomotion")
    flow_noise_px: float = setting(0.25, gt=0, doc="flow noise, for weights and gates")
    # residual rotation from the flow (what the gyro and odometry got wrong)
    rot_refine: bool = setting(True, doc="estimate the residual yaw and pitch of each flow interval from the flow "
                               "(for a body that pitches, which the yaw gyro does not see; on a weak field it "
                               "fits matching errors instead: rot_min_vectors, and see the README)")
    rot_min_vectors: int = setting(100, ge=1, doc="fewer flow vectors in the interval: no residual rotation is fitted "
                                   "(a weak field's matching errors fit as one: see the README)")
    rot_prior_rad: float = setting(0.01, gt=0, doc="prior spread of the residual rotation")
    rot_max_rad: float = setting(0.03, gt=0, doc="largest residual rotation accepted")
    # depth and TTC (seed 000 section 3, seed 001 eq. 6-8 and section 8)
    min_depth_speed_mps: float = setting(0.18, ge=0, doc="below this speed flow depth is not trusted (seed 001)")
    foe_exclusion_px: float = setting(10.0, ge=0, doc="vectors this close to the FOE are dropped")
    foe_exclusion_sigmas: float = setting(2.0, ge=0, doc="... and closer than where a point at foe_exclusion_range_m ...")
    foe_exclusion_range_m: float = setting(2.0, gt=0, doc="... would move less than this many flow-noise units")
    foe_soft_px: float = setting(30.0, ge=0, doc="weight d^2/(d^2+soft^2) of vectors near the FOE")
    min_radial_px: float = setting(1.5, ge=0, doc="least radial flow for a depth (its relative error is about flow noise over it)")
    obstacle_max_rel_error: float = setting(0.08, gt=0, doc="largest relative depth error (flow noise over radial flow) of an "
                                            "obstacle point: a far point that noise lengthened past min_radial_px lands too near")
    perp_tol_px: float = setting(0.8, gt=0, doc="largest flow across the radial direction ...")
    perp_tol_rel: float = setting(0.3, ge=0, doc="... plus this share of the radial flow")
    aperture_min: float = setting(0.3, ge=0, le=0.5, doc="least share of the image structure along a vector's radial direction (aperture problem)")
    tensor_half_px: int = setting(3, ge=1, le=10, doc="structure tensor window half-size")
    min_range_m: float = setting(0.2, gt=0)
    max_range_m: float = setting(8.0, gt=0)
    # the floor (seed 000 section 3.2)
    floor_tol_px: float = setting(0.5, ge=0, doc="flow within this of the predicted floor flow ...")
    floor_tol_rel: float = setting(0.15, ge=0, doc="... plus this share of it is floor")
    floor_height_m: float = setting(0.08, ge=0, doc="points lower than this are floor")
    max_obstacle_height_m: float = setting(2.0, gt=0, doc="points higher than this cannot be hit")
    # obstacle memory, histogram, obstacle map
    memory_s: float = setting(4.0, gt=0, doc="an obstacle out of view is remembered this long (driving: by the way "
                              "travelled, memory_travel_mps)")
    free_memory_s: float = setting(10.0, gt=0, doc="floor seen free out of view is remembered this long (floors stay; "
                                   "in view it is renewed or forgotten like obstacles)")
    memory_in_view_s: float = setting(0.8, gt=0, doc="... and in view, where fresh data replaces it")
    memory_travel_mps: float = setting(0.5, ge=0, doc="while the robot drives, an obstacle out of view ages as it "
                                       "travels: one second of memory_s per this many metres (never faster than the "
                                       "clock), so what it passed slowly is remembered while it is still beside the "
                                       "body; 0: by the clock")
    memory_points: int = setting(4000, ge=100, le=100_000, doc="cells of the obstacle memory")
    confirm_cell_m: float = setting(0.15, gt=0, doc="obstacle memory cell; temporal filter: a cell counts when ...")
    confirm_frames: int = setting(2, ge=1, le=10, doc="... this many frames saw a point in its cell")
    settled_frames: int = setting(8, ge=1, le=1000, doc="... and this many make it settled: a wall, not a person "
                                  "walking past (only settled cells make the robot back out of a place it is hemmed in)")
    see_through: bool = setting(False, doc="a remembered obstacle cell that floor seen beyond it, along the same line "
                                "of sight, shows was not there (the ray passes below the highest point seen in it) loses a "
                                "frame of its count each time (maps.ObstacleMemory.see_through); settled cells excepted. "
                                "Opt-in: over seeds 0-8 more runs reach success but doorway seed 0 does not (README)")
    see_through_margin_m: float = setting(0.05, ge=0, doc="... the ray at least this much below that point")
    see_through_depth_ratio: float = setting(2.0, ge=1, doc="... and the floor point beyond this many times the cell's range "
                                             "(flow depth errors: a real thing read at half its range is kept)")
    histogram_columns: int = setting(35, ge=7, doc="columns of the safety distribution histogram")
    histogram_span_deg: float = setting(70.0, gt=0, lt=180, doc="angular span of the histogram")
    histogram_depth_bins: int = setting(16, ge=2)
    column_min_points: int = setting(2, ge=1, doc="points a column needs to hold an obstacle")
    danger_ttc_s: float = setting(3.0, gt=0, doc="pre-check: below this TTC in the path, run the full avoidance")
    om_kp_m2: float = setting(2.25, gt=0, doc="obstacle map prox = Kp/r^2 (1.5 m threshold: Kp = 1.5^2)")
    om_margin_deg: float = setting(2.0, ge=0, doc="obstacle map: each point widens to +- this")
    om_unknown: float = setting(0.5, ge=0, le=1, doc="obstacle map value where nothing is known")
    om_bin_deg: float = setting(1.0, gt=0)
    ground_speed_worker: bool = setting(False, doc="ground speed (seed 003) in a child process, on another core "
                                        "(worker.py): its estimate of a frame comes on the next tick")
    ground_speed_worker_timeout_s: float = setting(1.0, gt=0, doc="a ground-speed call not answered this long is "
                                                   "a fault of ground speed (it only slows the robot)")
    # where the floor was seen free (pipeline.py)
    floor_at_ray: bool = setting(True, doc="floor seen free is placed where each floor point's ray meets the floor "
                                           "(exact), not at its flow depth (with little flow, several times too "
                                           "far: floor seen free behind a wall, or under a person standing in front)")
    # flow vectors on what the people detector saw move (movers.py)
    mover_veto: bool = setting(True, doc="a vector on a pixel the people detector saw move, far nearer than its column's "
                               "floor contact allows, is no obstacle (someone crossing far ahead read as a pole in front)")
    mover_dilate_px: int = setting(2, ge=0, le=10, doc="... the detector's moving pixels grown by this many of its own pixels")
    mover_depth_ratio: float = setting(2.0, gt=1, doc="... nearer than its column's floor contact allows by this factor")
    # moving objects (seed 004; [perception.moving] of a board file)
    moving: MovingParams = field(default_factory=MovingParams)
    # someone walking head-on, seen from far ([perception.looming]; looming.py)
    looming: LoomingParams = field(default_factory=LoomingParams)

    def __post_init__(self):
        if self.lk_detector not in ("fast", "gridfast", "orb"):
            raise ValueError(f"lk_detector: expected fast, gridfast or orb, got {self.lk_detector!r}")
        if self.min_range_m >= self.max_range_m:
            raise ValueError("min_range_m must be below max_range_m")
