"""Which bundles the pipeline runs the tag stage on (:func:`studio.pipeline.tags._wants_tags`): a tongs
bundle, or any tag with a size, from the settings or from meta.json (``tag_size`` or per-id ``tag_sizes``)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.io import open_bundle  # noqa: E402
from studio.pipeline import StageCache, extract  # noqa: E402
from studio.pipeline.tags import _wants_tags  # noqa: E402
from studio.settings import PerceptionSettings  # noqa: E402
from studio.synth import generate  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def _frame_cache(tmp_frame_cache):
    """Decoded-frame caches of this module's bundles go to a temporary folder."""


@pytest.fixture(scope="module")
def pick(tmp_path_factory) -> Path:
    return generate("pick_place", tmp_path_factory.mktemp("tags") / "pick", seed=5, frames=30)


def _with_meta(src: Path, dst: Path, **fields) -> Path:
    """A copy of the bundle ``src`` whose meta.json has ``fields`` added (frames linked, not copied)."""
    dst.mkdir()
    for p in src.iterdir():
        if p.name != "meta.json":
            (dst / p.name).symlink_to(p)
    meta = json.loads((src / "meta.json").read_text())
    meta.update(fields)
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


def test_meta_tag_sizes_turn_the_tag_stage_on(pick: Path, tmp_path: Path):
    st = PerceptionSettings()
    plain = open_bundle(pick)
    assert plain.meta.tag_size is None and not plain.meta.tag_sizes and plain.meta.task != "tongs"
    assert not _wants_tags(plain, st)
    per_id = open_bundle(_with_meta(pick, tmp_path / "per_id", tag_sizes={"10": 0.034}))
    assert per_id.meta.tag_sizes == {10: 0.034}
    assert _wants_tags(per_id, st)                                            # meta.json: one id's size
    assert _wants_tags(open_bundle(_with_meta(pick, tmp_path / "every", tag_size=0.05)), st)
    assert not _wants_tags(per_id, PerceptionSettings(tags=False))            # the settings' choice wins
    assert _wants_tags(plain, PerceptionSettings.model_validate({"tongs": {"tag_sizes": {3: 0.02}}}))
    assert _wants_tags(plain, PerceptionSettings(tag_size=0.04))


def test_extract_runs_the_tag_stage_for_meta_tag_sizes(pick: Path, tmp_path: Path):
    per_id = open_bundle(_with_meta(pick, tmp_path / "per_id", tag_sizes={"10": 0.034}))
    with_tags = extract(per_id, cache=StageCache(), parallel=False, preload_frames=False)
    without = extract(open_bundle(pick), cache=StageCache(), parallel=False, preload_frames=False)
    assert without.tags is None and "tags_s" not in without.timing
    assert with_tags.tags is not None and len(with_tags.tags) == len(per_id) and "tags_s" in with_tags.timing
