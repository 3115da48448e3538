"""The tongs' state-action arrays (DeepClaw style) from an extraction's ``tongs`` JSON."""

from __future__ import annotations

import numpy as np

from studio.exports.formats import ExportNotAvailable


def tongs_result_from_json(d: dict, smoothing_window: int = 5):
    """A :class:`studio.perception.tongs.TongsResult` from its ``to_json()`` (the extraction's ``tongs``);
    ``object_world`` is not in the JSON and comes back as NaN."""
    from studio.perception.tongs import TongsResult

    def arr(key):
        return np.array([np.nan if x is None else float(x) for x in d.get(key) or []], float)

    T = [None if x is None else np.asarray(x, float) for x in d.get("T_world_tcp") or []]
    n = len(T)
    return TongsResult(fps=float(d.get("fps") or 30.0), T_world_tcp=T, tcp_source=list(d.get("tcp_source") or ["none"] * n),
                       opening_width=arr("opening_width"), width_source=list(d.get("width_source") or ["none"] * n),
                       d1=arr("d1"), d2=arr("d2"), d3=arr("d3"), object_world=np.full((n, 3), np.nan),
                       events=list(d.get("events") or []), contact_windows=[list(w) for w in d.get("contact_windows") or []],
                       grasp_widths=list(d.get("grasp_widths") or []), phases=list(d.get("phases") or []),
                       warnings=list(d.get("warnings") or []), smoothing_window=int(smoothing_window))


def tongs_arrays(tongs: dict | None, fps: float | None = None, smoothing_window: int = 5) -> dict[str, np.ndarray]:
    """The DeepClaw-style state-action arrays (:func:`studio.perception.tongs.state_action_arrays`) of an
    extraction's ``tongs`` JSON. Raises :class:`ExportNotAvailable` when the demonstration has no tongs."""
    from studio.perception.tongs import state_action_arrays

    if not tongs or not tongs.get("T_world_tcp"):
        raise ExportNotAvailable("this demonstration has no tongs (no tongs AprilTags were seen), so there are no "
                                 "state-action arrays; the npz export needs a tongs demonstration")
    res = tongs_result_from_json(tongs, smoothing_window)
    return state_action_arrays(res, fps=fps or res.fps, smoothing_window=smoothing_window)


