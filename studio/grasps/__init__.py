"""Grasp proposals from the depth point cloud (the RoboCup@Home pipeline).

``propose_grasps`` crops the object's depth pixels (several frames before contact fused, the hand left
out), removes the table and walls (RANSAC), keeps the object's Euclidean cluster and samples parallel-jaw
grasps on it for a given gripper, ranked by antipodal quality, distance to the demonstrated contact
point (lowered onto the object's top when it floats above it, as a palm's grasp point does), closeness of
the approach to a preferred axis, depth (the object's extremes at the middle of the pads), narrowness and
a level closing axis. ``snap`` moves a pose edited by hand to the nearest candidate.
:mod:`studio.grasps.simcheck` tests a grasp in MuJoCo on a synthetic demonstration's true object.

Measured (``studio bench grasps --seeds 10``: seeds 0-9 per task, 640x480, Panda hand, on a 2-core machine
at load average ~11): the chosen grasp succeeds in the MuJoCo check for 10/10 toys, 10/10 box lids (opened
>= 20 degrees by the handle), 10/10 cubes (under the tongs); 234 of its 238 neighbours within 1 cm / 15
degrees succeed too. Before the depth, level and contact-point changes the chosen toy grasp dropped the
toy on 5/5 seeds 0-4 (pads above its widest section). With a weaker gripper (15 N) and friction 0.5 the
chosen grasps still succeed 29/30. Proposal time per object (medians of 3 runs, then over seeds): 45 ms
CPU / 127 ms wall toy, 78 / 178 ms box, 41 / 97 ms cube (load average ~11 on 2 cores).

Frames and units: world z up, metres; pixel boxes ``[x0, y0, x1, y1]``; ``T_world_grasp`` is the
end-effector frame of :mod:`studio.planning.retarget` (z = approach, y = closing axis, x = y cross z, origin at
the grasp centre between the finger pads; see :mod:`studio.grasps.candidates`).

Bad data (an empty box, only table in it, an object wider than the gripper opens, no depth) gives a
:class:`GraspResult` with no candidates and a warning naming the problem and the fix; :class:`GraspError`
is raised only for misuse by a caller (wrong list lengths, a frame outside the video).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.errors import StudioError
from studio.grasps.candidates import (DepthView, GraspCandidate, GripperGeometry, SamplerConfig, drop_onto_top,
                                      estimate_normals, sample_candidates)
from studio.grasps.cloud import crop_frames, fusion_frames, voxel_downsample
from studio.grasps.segment import ClusterInfo, Plane, find_table, segment_object
from studio.perception.geometry import TablePlane, depth_to_points
from studio.transforms import apply, invert, rotation_angle

__all__ = ["GraspCandidate", "GraspError", "GraspResult", "GraspSettings", "GripperGeometry", "ClusterInfo",
           "propose_grasps", "propose_from_cloud", "snap"]


class GraspError(StudioError):
    """A grasp function was called wrongly (a programmer's mistake, not bad data)."""


class GraspSettings(BaseModel):
    """How grasps are proposed and ranked."""

    model_config = ConfigDict(extra="forbid")
    preferred_axis: Literal["top_down", "camera", "none"] = Field(
        "top_down", description="approach to favour: 'top_down' (straight down), 'camera' (along the camera-object "
        "axis, as the RoboCup@Home filter), 'none'")
    weight_antipodal: float = Field(1.0, ge=0.0, le=10.0, description="weight of the antipodal quality (surface "
                                    "normals at the contacts along the closing axis)")
    weight_contact: float = Field(1.0, ge=0.0, le=10.0, description="weight of the closeness to the demonstrated "
                                  "contact point")
    weight_axis: float = Field(0.5, ge=0.0, le=10.0, description="weight of the closeness of the approach to the "
                               "preferred axis")
    weight_centring: float = Field(0.25, ge=0.0, le=10.0, description="weight of the contacts lying at the middle of "
                                   "the pads (a deep grasp), not at the finger tips or roots")
    antipodal_cone_deg: float = Field(35.0, gt=0.0, le=90.0, description="a contact point counts as antipodal "
                                      "when its surface normal is within this angle of the closing axis (linearly "
                                      "less the farther from it)")
    weight_narrow: float = Field(0.5, ge=0.0, le=10.0, description="weight of closing where the object is locally "
                                 "narrowest (across a bar, square to a box's faces, across a toy's narrow side)")
    weight_level: float = Field(0.5, ge=0.0, le=10.0, description="weight of a horizontal closing axis (an "
                                "object on a table is held by friction against its weight, and a tilted squeeze "
                                "pushes a curved object out of the pads)")
    weight_balance: float = Field(0.0, ge=0.0, le=10.0, description="weight of a balanced grasp: the object's "
                                  "centroid near the plane of the closing and approach axes (no lever arm); off by default: "
                                  "the points' centroid leans towards the camera, and the plan picks among the "
                                  "proposals by the object's axis instead (studio.grasps.choice)")
    balance_sigma_m: float = Field(0.03, gt=0.0, le=0.5, description="centroid offset (m) at which the balance "
                                   "part falls to 1/e")
    narrow_scale_m: float = Field(0.005, gt=0.0, le=0.1, description="extra width (over the narrowest nearby "
                                  "closing direction) at which the narrowness part falls to 0.37")
    contact_sigma_m: float = Field(0.02, gt=0.0, le=0.5, description="distance to the contact point at which its "
                                   "score part falls to 0.61")
    contact_depth_weight: float = Field(0.6, ge=0.0, le=1.0, description="how much the offset from the contact "
                                        "point along the approach axis counts (the depth follows from the shape)")
    normal_neighbours: int = Field(8, ge=4, le=50, description="neighbours of each point for its surface normal (PCA)")
    n_samples: int = Field(120, ge=8, le=2000, description="seed points sampled on the cluster")
    approaches_per_sample: int = Field(6, ge=1, le=26, description="approach directions tried per seed point")
    contact_fraction: float = Field(0.4, ge=0.0, le=1.0, description="share of the seeds taken near the contact point")
    voxel_size_m: float = Field(0.005, ge=0.001, le=0.03, description="voxel edge for downsampling the fused cloud")
    max_sample_points: int = Field(2000, ge=100, le=100000, description="a larger object cluster is downsampled "
                                   "to about this many points for the grasp sampling (a coarser voxel; the time "
                                   "per grasp grows with the points)")
    fuse_frames: int = Field(4, ge=1, le=30, description="frames before contact fused into the cloud")
    box_margin_px: float = Field(6.0, ge=0.0, le=200.0, description="pixels added around the object box")
    pixel_step: int = Field(2, ge=1, le=8, description="use every n-th depth pixel in the box")
    table_threshold_m: float = Field(0.007, ge=0.001, le=0.05, description="points closer than this above the table "
                                     "are table")
    plane_threshold_m: float = Field(0.006, ge=0.001, le=0.05, description="RANSAC inlier distance for planes")
    wall_max_fraction: float = Field(0.5, ge=0.0, le=1.0, description="a vertical plane holding more of the crop "
                                     "than this is kept as part of the object (e.g. a box side)")
    cluster_tolerance_m: float = Field(0.012, ge=0.002, le=0.1, description="points closer than this belong to the "
                                       "same cluster")
    min_cluster_points: int = Field(30, ge=3, le=10000, description="smallest object cluster, in voxels")
    width_margin_m: float = Field(0.004, ge=0.0, le=0.05, description="the object must be this much narrower than "
                                  "the opening")
    table_clearance_m: float = Field(0.003, ge=0.0, le=0.05, description="lowest gripper height above the table")
    min_points_between_pads: int = Field(8, ge=1, le=1000, description="fewest cloud points (voxels) between the "
                                         "pads for a grasp: fewer is a sliver of noise, not a hold")
    max_collision_points: int = Field(1, ge=0, le=100, description="cloud points tolerated inside the fingers or palm "
                                      "(depth noise)")
    nms_distance_m: float = Field(0.01, ge=0.0, le=0.2, description="candidates closer than this and turned less "
                                  "than nms_angle_deg are duplicates")
    nms_angle_deg: float = Field(20.0, ge=0.0, le=180.0, description="see nms_distance_m")
    seed: int = Field(0, ge=0, description="random seed of the sampling (results are deterministic)")


@dataclass
class GraspResult:
    """Output of :func:`propose_grasps`.

    candidates: best first (at most ``top``). cluster: the object's cluster or None. warnings: problems
    in words, each with a fix. frames: the frames fused. table: the table plane used (or None).
    planes: the planes found in the crop. pool: every valid candidate before duplicates were
    suppressed, best first (for :meth:`near`). stats: hypothesis counts of the coarse pass ('evaluated', 'valid',
    and the rejections 'too_few_points', 'too_wide', 'collides_with_points', 'below_table',
    'finger_in_unseen_space'), 'min_width_mm', and 'refined_valid' (valid after refinement). timing: seconds
    per stage.
    """

    candidates: list[GraspCandidate]
    cluster: ClusterInfo | None
    warnings: list[str] = field(default_factory=list)
    frames: list[int] = field(default_factory=list)
    table: TablePlane | None = None
    planes: list[Plane] = field(default_factory=list)
    stats: dict[str, int] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    pool: list[GraspCandidate] = field(default_factory=list)

    def near(self, T_world_grasp: np.ndarray, max_distance_m: float = 0.01, max_angle_deg: float = 15.0
             ) -> list[GraspCandidate]:
        """The valid candidates of the whole pool (before duplicates were suppressed), best first, whose centre
        is within ``max_distance_m`` of ``T_world_grasp``'s and whose orientation is within ``max_angle_deg``
        of it (a half turn about the approach being the same grasp)."""
        T = np.asarray(T_world_grasp, float)
        flip = np.diag([-1.0, -1.0, 1.0])
        return [c for c in self.pool if np.linalg.norm(c.position - T[:3, 3]) <= max_distance_m and
                np.degrees(min(rotation_angle(T[:3, :3], c.T_world_grasp[:3, :3]),
                               rotation_angle(T[:3, :3], c.T_world_grasp[:3, :3] @ flip))) <= max_angle_deg]

    @property
    def best(self) -> GraspCandidate | None:
        return self.candidates[0] if self.candidates else None

    def to_json(self) -> dict:
        """Plain-list form for the API (cluster points left out)."""
        return {"candidates": [c.to_json() for c in self.candidates],
                "cluster": self.cluster.to_json() if self.cluster is not None else None,
                "warnings": list(self.warnings), "frames": list(self.frames),
                "table_height": None if self.table is None else round(float(self.table.height), 5),
                "stats": dict(self.stats), "timing": {k: round(v, 4) for k, v in self.timing.items()}}


def _sampler_config(settings: GraspSettings) -> SamplerConfig:
    return SamplerConfig(
        n_samples=settings.n_samples, approaches_per_sample=settings.approaches_per_sample,
        contact_fraction=settings.contact_fraction, preferred_axis=settings.preferred_axis,
        width_margin_m=settings.width_margin_m, table_clearance_m=settings.table_clearance_m,
        max_collision_points=settings.max_collision_points, min_region_points=settings.min_points_between_pads,
        weights={"antipodal": settings.weight_antipodal, "contact": settings.weight_contact,
                 "axis": settings.weight_axis, "centring": settings.weight_centring,
                 "narrow": settings.weight_narrow, "level": settings.weight_level,
                 "balance": settings.weight_balance}, narrow_scale_m=settings.narrow_scale_m,
        balance_sigma_m=settings.balance_sigma_m,
        contact_sigma_m=settings.contact_sigma_m, contact_depth_weight=settings.contact_depth_weight,
        normal_k=settings.normal_neighbours, antipodal_cone_deg=settings.antipodal_cone_deg, nms_distance_m=settings.nms_distance_m,
        nms_angle_deg=settings.nms_angle_deg, seed=settings.seed)


def _check_box(box, name: str) -> None:
    if box is None:
        return
    try:
        ok = len(box) == 4 and all(np.isfinite(float(v)) for v in box)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise GraspError(f"{name} must be [x0, y0, x1, y1] pixels or None, got {box!r}")


def _reason_warnings(stats: dict[str, int], gripper: GripperGeometry, cluster: ClusterInfo) -> list[str]:
    """Why no candidate survived, in words, with a fix."""
    ev = max(1, stats.get("evaluated", 0))
    wide, coll, low = stats.get("too_wide", 0), stats.get("collides_with_points", 0), stats.get("below_table", 0)
    open_cm = gripper.max_opening_m * 100
    narrow = float(np.min(cluster.extents)) if cluster is not None else float("nan")
    if (wide >= max(coll, low) and wide > 0.3 * ev) or narrow > gripper.max_opening_m:
        return [f"the object is wider than the gripper opens: {narrow * 100:.1f} cm across its narrowest side, the "
                f"gripper opens {open_cm:.1f} cm; use a gripper with a larger opening, or grasp a handle or edge "
                "(draw the object box around that part)"]
    if stats.get("finger_in_unseen_space", 0) > max(coll, low):
        return ["every grasp would put a finger behind the object, where the camera saw nothing: only one side "
                "is seen; film the object from where the robot will grasp it, or give the grasp by hand"]
    if low >= coll:
        return ["every grasp would put the fingers below the table top: the object is too flat for this gripper; "
                "use a gripper with shorter fingers or a suction tool"]
    return ["every grasp collides with the cloud around the object (clutter, a wall or the hand): clear the "
            "scene, tighten the object box, or raise max_collision_points if the depth is noisy"]


def propose_from_cloud(points_world: np.ndarray, pixels: np.ndarray, box, camera_position: np.ndarray,
                       table: TablePlane | None, contact_point_world: np.ndarray | None, gripper: GripperGeometry,
                       settings: GraspSettings, top: int = 10, K: np.ndarray | None = None,
                       T_world_camera: np.ndarray | None = None) -> GraspResult:
    """Grasps from an already cropped cloud (``points_world`` (N, 3) with their ``pixels`` (N, 2)).

    The cloud is voxelised, segmented (table and walls out, the object's cluster kept) and sampled.
    ``camera_position``: world (3,). ``table``: the support plane, or None to find it in the crop.
    With the camera's ``K`` and ``T_world_camera``, grasps with a finger in space the camera did not see
    (behind the object) are rejected.
    """
    t0 = time.perf_counter()
    timing: dict[str, float] = {}
    warnings: list[str] = []
    pts = np.asarray(points_world, float).reshape(-1, 3)
    good = np.all(np.isfinite(pts), axis=1)
    pts, pix = pts[good], np.asarray(pixels, float).reshape(-1, 2)[good]
    if len(pts) == 0:
        return GraspResult([], None, ["no depth readings inside the object box: the box is on a hole in the depth "
                                      "or outside the image; redraw the box or check the depth frames"],
                           table=table, timing={"total": time.perf_counter() - t0})
    # voxel centres and the mean pixel of each (the camera is fixed)
    vox, _, vpix = voxel_downsample(pts, settings.voxel_size_m, extra=pix)
    timing["voxel"] = time.perf_counter() - t0
    t1 = time.perf_counter()
    seg = segment_object(vox, vpix, box, np.asarray(camera_position, float), table,
                         cluster_tolerance=settings.cluster_tolerance_m, min_points=settings.min_cluster_points,
                         table_threshold=settings.table_threshold_m, plane_threshold=settings.plane_threshold_m,
                         wall_max_fraction=settings.wall_max_fraction, seed=settings.seed,
                         touched=contact_point_world)
    timing["segment"] = time.perf_counter() - t1
    table = seg.table
    warnings.extend(seg.warnings)
    if seg.cluster is None:
        timing["total"] = time.perf_counter() - t0
        return GraspResult([], None, warnings, table=table, planes=seg.planes, timing=timing)
    if table is None:
        warnings.append("no table plane found in or around the object box: grasps are not checked against the table; "
                        "include some table in the box or the view")
    t2 = time.perf_counter()
    cl = seg.cluster
    # a large object (a box) is sampled on a coarser grid: the cost grows with the points in each grasp's
    # slab, the quality hardly (a 19 mm handle bar is still 2-3 voxels across at 8 mm)
    obj_pts, obs = cl.points, seg.obstacles
    if len(obj_pts) > settings.max_sample_points:
        coarse = settings.voxel_size_m * float(np.sqrt(len(obj_pts) / settings.max_sample_points))
        obj_pts, _ = voxel_downsample(obj_pts, coarse)
        if len(obs):
            obs, _ = voxel_downsample(obs, coarse)
    normals = estimate_normals(obj_pts, settings.normal_neighbours, np.asarray(camera_position, float))
    # obstacles: only those within reach of the object matter
    reach = gripper.max_opening_m + gripper.finger_depth_m + gripper.palm_depth_m + gripper.palm_length_m / 2
    if len(obs):
        lo, hi = obj_pts.min(axis=0) - reach, obj_pts.max(axis=0) + reach
        obs = obs[np.all((obs >= lo) & (obs <= hi), axis=1)]
    cp = None if contact_point_world is None else np.asarray(contact_point_world, float).reshape(3)
    view = None
    if K is not None and T_world_camera is not None:
        # what the camera saw of the object itself (space hidden by the hand or a tool in front is not
        # evidence of the object): the raw readings in the cluster's voxels
        on = _in_voxels(pts, cl.points, settings.voxel_size_m)
        view = DepthView.from_points(pts[on], pix[on], K, invert(np.asarray(T_world_camera, float)))
    cands, stats, pool = sample_candidates(obj_pts, normals, obs, table, np.asarray(camera_position, float), cp,
                                     gripper, _sampler_config(settings), view=view)
    timing["candidates"] = time.perf_counter() - t2
    if not cands:
        warnings.extend(_reason_warnings(stats, gripper, cl))
    elif cp is not None and np.linalg.norm(cands[0].position - drop_onto_top(cp, obj_pts)) > 0.05:
        far = np.linalg.norm(cands[0].position - drop_onto_top(cp, obj_pts))
        warnings.append(f"the best grasp is {far * 100:.1f} cm from the demonstrated contact point (lowered onto "
                        "the object's top): no valid grasp near it; check the contact point or the gripper")
    timing["total"] = time.perf_counter() - t0
    return GraspResult(cands[:top], cl, warnings, table=table, planes=seg.planes, stats=stats, timing=timing,
                       pool=pool)


def _in_voxels(points: np.ndarray, centres: np.ndarray, voxel: float) -> np.ndarray:
    """(N,) True for the ``points`` that lie in one of the voxels (edge ``voxel``, m, on the world grid of
    :func:`voxel_downsample`) whose mean points are ``centres``."""
    if len(points) == 0 or len(centres) == 0:
        return np.zeros(len(points), bool)
    kp = np.floor(points / voxel).astype(np.int64)
    kc = np.floor(centres / voxel).astype(np.int64)
    lo = np.minimum(kp.min(axis=0), kc.min(axis=0))
    kp -= lo
    kc -= lo
    dims = np.maximum(kp.max(axis=0), kc.max(axis=0)) + 1
    fp = (kp[:, 0] * dims[1] + kp[:, 1]) * dims[2] + kp[:, 2]
    fc = (kc[:, 0] * dims[1] + kc[:, 1]) * dims[2] + kc[:, 2]
    return np.isin(fp, fc)


def _frame_table(depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, seed: int,
                 crop_points: np.ndarray | None = None) -> TablePlane | None:
    """The table in a whole frame: the plane the object's crop (``crop_points`` (N, 3) world m) stands on,
    its lowest points' z (5th percentile) bounding it (the floor, seen by a far camera, is lower)."""
    p = depth_to_points(depth, K, 12).reshape(-1, 3)      # every 12th pixel: ~2000 points over 640 x 480
    p = apply(T_world_camera, p[np.isfinite(p[:, 2])])
    support = None
    if crop_points is not None and len(crop_points):
        z = np.asarray(crop_points, float).reshape(-1, 3)[:, 2]
        z = z[np.isfinite(z)]
        support = float(np.percentile(z, 5)) if len(z) else None
    return find_table(p, threshold=0.008, min_fraction=0.15, seed=seed, support_z=support)


def propose_grasps(bundle, object_boxes: Sequence[Sequence[float] | None], hand_boxes: Sequence[Sequence[float] | None],
                   contact_frame: int, contact_point_world: Sequence[float] | np.ndarray | None,
                   gripper: GripperGeometry | None = None, settings: GraspSettings | None = None,
                   top: int = 10) -> GraspResult:
    """Ranked parallel-jaw grasps on the demonstration's object.

    ``bundle``: a :class:`studio.io.Bundle` with depth. ``object_boxes`` / ``hand_boxes``: per frame
    ``[x0, y0, x1, y1]`` pixels or None (one entry per frame). ``contact_frame``: the first frame of
    contact; frames before it whose hand box does not overlap the object box are fused.
    ``contact_point_world``: the demonstrated grasp point (world, m) or None. ``top``: candidates kept.
    """
    t0 = time.perf_counter()
    gripper = gripper or GripperGeometry.panda()
    settings = settings or GraspSettings()
    if not isinstance(gripper, GripperGeometry) or not isinstance(settings, GraspSettings):
        raise GraspError("gripper must be a GripperGeometry and settings a GraspSettings")
    n = len(bundle)
    if len(object_boxes) != n or len(hand_boxes) != n:
        raise GraspError(f"object_boxes and hand_boxes need one entry per frame ({n}), got "
                         f"{len(object_boxes)} and {len(hand_boxes)}")
    if not 0 <= int(contact_frame) < n:
        raise GraspError(f"contact_frame {contact_frame} is outside the demonstration's frames 0..{n - 1}")
    if top < 1:
        raise GraspError(f"top must be at least 1, got {top}")
    for i, (ob, hb) in enumerate(zip(object_boxes, hand_boxes, strict=False)):
        _check_box(ob, f"object_boxes[{i}]")
        _check_box(hb, f"hand_boxes[{i}]")
    cp = None
    if contact_point_world is not None:
        cp = np.asarray(contact_point_world, float).reshape(-1)
        if cp.shape != (3,):
            raise GraspError(f"contact_point_world must be 3 numbers (world, m), got shape {cp.shape}")
        if not np.all(np.isfinite(cp)):
            cp = None
    if not bundle.has_depth:
        return GraspResult([], None, ["the demonstration has no depth frames: grasp proposals need depth; import "
                                      "or record the aligned depth stream"])
    frames, warnings = fusion_frames(object_boxes, hand_boxes, int(contact_frame), settings.fuse_frames)
    if not frames:
        return GraspResult([], None, warnings)
    meta = bundle.meta
    depths = [bundle.depth(f) for f in frames]
    crop = crop_frames(depths, frames, meta.K, meta.T_world_camera, object_boxes, hand_boxes,
                       settings.box_margin_px, settings.pixel_step)
    t_crop = time.perf_counter() - t0
    if len(crop.points) == 0:
        return GraspResult([], None, warnings + [
            f"the object box contains no depth readings in frames {frames}: the box is on a hole in the depth, "
            "outside the image or empty; redraw the box around the object or check the depth"], frames=frames,
            timing={"crop": t_crop, "total": time.perf_counter() - t0})
    t1 = time.perf_counter()
    table = _frame_table(depths[-1], meta.K, meta.T_world_camera, settings.seed, crop.points)
    t_table = time.perf_counter() - t1
    box = object_boxes[frames[-1]]
    cam = meta.T_world_camera[:3, 3]
    res = propose_from_cloud(crop.points, crop.pixels, box, cam, table, cp, gripper, settings, top, meta.K,
                             meta.T_world_camera)
    res.warnings = warnings + res.warnings
    res.frames = frames
    res.timing = {"crop": t_crop, "table": t_table, **res.timing, "total": time.perf_counter() - t0}
    return res


def _pose_distance(T_a: np.ndarray, T_b: np.ndarray, metres_per_rad: float) -> tuple[float, bool]:
    """Distance (m) between two grasp poses (position + ``metres_per_rad`` x angle), treating a grasp turned
    by 180 degrees about its approach axis as the same grasp. Returns (distance, flipped)."""
    flip = np.diag([-1.0, -1.0, 1.0])
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    a0 = rotation_angle(T_a[:3, :3], T_b[:3, :3])
    a1 = rotation_angle(T_a[:3, :3], T_b[:3, :3] @ flip)
    return dp + metres_per_rad * min(a0, a1), a1 < a0


def snap(T_world_ee_edited: np.ndarray, candidates: Sequence[GraspCandidate], metres_per_rad: float = 0.05,
         max_distance_m: float | None = None) -> GraspCandidate | None:
    """The candidate nearest to a hand-edited pose ``T_world_ee_edited`` (4, 4).

    Distance = position distance (m) + ``metres_per_rad`` x rotation angle (rad); a parallel-jaw grasp is
    symmetric under a half turn about its approach axis, so the returned candidate is turned that way
    when that is nearer to the edit (same grasp, no gizmo jump). None when there are no candidates or the
    nearest is farther than ``max_distance_m``.
    """
    T = np.asarray(T_world_ee_edited, float)
    if T.shape != (4, 4):
        raise GraspError(f"T_world_ee_edited must be a 4x4 matrix, got shape {T.shape}")
    best, best_d, best_flip = None, np.inf, False
    for c in candidates:
        d, flipped = _pose_distance(T, c.T_world_grasp, metres_per_rad)
        if d < best_d:
            best, best_d, best_flip = c, d, flipped
    if best is None or (max_distance_m is not None and best_d > max_distance_m):
        return None
    if best_flip:
        Tf = best.T_world_grasp.copy()
        Tf[:3, :3] = Tf[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
        return GraspCandidate(Tf, best.width, best.score, dict(best.parts), best.approach)
    return best
