"""Tag sizes come from the user (meta.json per id and for every id, --tag-size for every id or one id),
never from a default; a size the depth contradicts is named with its fix. Real photos: dt-apriltags-test
(K, 0.065 m tags) and visp-rbt-rgbd (aligned depth, 0.0955 m tags), read in place."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from studio.errors import BundleError, SettingsError
from studio.perception.tag_sizes import TagSizes, depth_size_warnings, parse_tag_size_args
from studio.perception.tags import TagDetector
from studio.perception.tongs import TagPoser, TongsSettings

ROOT = Path(__file__).resolve().parents[1]
DATA = next((p for p in (ROOT.parent / "shared" / "data", ROOT.parent.parent / "shared" / "data") if p.is_dir()),
            ROOT.parent / "shared" / "data")


def _need(sub: str) -> Path:
    if not (DATA / sub).is_dir():
        pytest.skip(f"{DATA / sub} is not there (the shared real test data; see its PROVENANCE.md)")
    return DATA


def _meta(K, tag_size=None, tag_sizes=None, depth_scale=0.001):
    return SimpleNamespace(K=np.asarray(K, float), tag_size=tag_size, tag_sizes=tag_sizes, distortion=None,
                           depth_scale=depth_scale)


def test_precedence_of_the_sources():
    meta = _meta(np.eye(3), tag_size=0.024, tag_sizes={10: 0.034})
    s = TagSizes.resolve(TongsSettings(), meta, [10])
    assert s.of(0) == 0.024 and s.of(10) == 0.034                     # meta.json: per id, else for every id
    s = TagSizes.resolve(TongsSettings(tag_size=0.053), meta, [10])
    assert s.of(0) == 0.053 and s.of(10) == 0.053                     # --tag-size M: every id, the object's too
    s = TagSizes.resolve(TongsSettings(tag_size=0.053, tag_sizes={10: 0.03}), meta, [10])
    assert s.of(0) == 0.053 and s.of(10) == 0.03                      # --tag-size 10=M beats it
    s = TagSizes.resolve(TongsSettings(object_tag_size=0.04), _meta(np.eye(3), tag_size=0.024), [10])
    assert s.of(10) == 0.04 and s.of(3) == 0.024                      # a settings file's object-tag size
    none = TagSizes.resolve(TongsSettings(), _meta(np.eye(3)), [10])
    assert not none.any and none.of(10) is None                       # no default: the user gives sizes


def test_tag_size_arguments():
    assert parse_tag_size_args(None) == (None, {})
    assert parse_tag_size_args(["0.053", "10=0.034", "3=0.02"]) == (0.053, {10: 0.034, 3: 0.02})
    for bad in ("big", "10=abc", "x=0.03", "-1=0.03", "0", "10=2"):
        with pytest.raises(SettingsError) as e:
            parse_tag_size_args([bad])
        assert str(e.value) == (f"--tag-size {bad}: give the tag's black square in metres for every id (--tag-size "
                                "0.053) or for one id (--tag-size 10=0.034)")


def test_cli_rejects_a_bad_tag_size_in_one_line(bundle_dir, capsys):
    from app.cli import main

    assert main(["extract", str(bundle_dir), "--tag-size", "10=abc"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--tag-size 10=abc" in err[0] and "Traceback" not in err[0]


def test_meta_json_tag_sizes(bundle_dir):
    from studio.io import open_bundle

    p = bundle_dir / "meta.json"
    meta = json.loads(p.read_text())
    p.write_text(json.dumps({**meta, "tag_sizes": {"10": 0.034, "3": 0.05}}))
    b = open_bundle(bundle_dir)
    assert b.meta.tag_sizes == {10: 0.034, 3: 0.05}
    assert b.meta.to_json()["tag_sizes"] == {"3": 0.05, "10": 0.034}
    p.write_text(json.dumps({**meta, "tag_sizes": {"ten": 0.034}}))
    with pytest.raises(BundleError, match=r"'tag_sizes' entry 'ten': 0.034 is not a tag id and a size in metres"):
        open_bundle(bundle_dir)


def test_the_object_tag_takes_the_users_size_on_real_photos():
    """The issue-12 finding: tag 10 (the tongs' object tag) took 34 mm even with --tag-size. Here the
    dt-apriltags photos' tag 76 is made the object tag: it is posed with the size the user gave."""
    from benchmarks.tags import dt_images

    _need("dt-apriltags-test")
    name, gray, K, size = next(x for x in dt_images(DATA) if x[0] == "test_image_rotation_0.png")
    assert size == 0.065
    reference = TagDetector().detect(gray, K, size)                    # the whole library with the true size
    r_true = float(np.linalg.norm(reference[0].T_camera_tag[:3, 3]))
    assert 0.19 < r_true < 0.22                                        # ~0.2 m from the camera

    def posed(settings: TongsSettings, meta) -> tuple[float, float]:
        dets = TagDetector().detect_corners(gray)
        TagPoser(meta, settings, has_depth=False)(dets, None)
        (d,) = dets
        return d.tag_size, float(np.linalg.norm(d.T_camera_tag[:3, 3]))

    st = TongsSettings(object_tags=[76], tag_size=0.065)                # studio extract --tag-size 0.065
    s, r = posed(st, _meta(K))
    assert s == 0.065 and r == pytest.approx(r_true, rel=1e-3)
    s, r = posed(st.model_copy(update={"tag_sizes": {76: 0.0325}}), _meta(K))   # --tag-size 76=0.0325
    assert s == 0.0325 and r == pytest.approx(r_true / 2, rel=1e-3)
    s, r = posed(TongsSettings(object_tags=[76]), _meta(K, tag_sizes={76: 0.065}))   # meta.json per id
    assert s == 0.065 and r == pytest.approx(r_true, rel=1e-3)
    dets = TagDetector().detect_corners(gray)                          # no size anywhere: corners, no pose
    TagPoser(_meta(K), TongsSettings(object_tags=[76]), has_depth=False)(dets, None)
    assert dets[0].T_camera_tag is None


@pytest.fixture(scope="module")
def visp():
    from benchmarks.tags import visp_sequence

    _need("visp-rbt-rgbd")
    seq = visp_sequence(DATA)
    seq["frames"] = seq["frames"][::4]                                 # 9 frames are enough
    return seq


def _visp_tags(visp, sizes: dict | None, every: float | None) -> list[list]:
    """Tags of the sequence posed as the tongs stage does (TagPoser, raw depth, fast refinement)."""
    meta = _meta(visp["K"], tag_size=every, tag_sizes=sizes)
    poser = TagPoser(meta, TongsSettings(object_tags=[11]), has_depth=True)
    out = []
    for _, rgb, depth in visp["frames"]:
        raw = np.where(np.isfinite(depth), np.round(depth / 0.001), 0).astype(np.uint16)
        dets = TagDetector().detect_corners(rgb)
        poser(dets, raw)
        out.append(dets)
    return out


def test_a_size_the_depth_contradicts_is_named_with_its_fix(visp):
    assert visp["tag_size"] == 0.0955
    assert depth_size_warnings(_visp_tags(visp, None, 0.0955)) == []        # the true size: no warning
    tags = _visp_tags(visp, {4: 0.034}, 0.0955)                            # tag 4 given the old 34 mm default
    (w,) = depth_size_warnings(tags)
    assert w.startswith("tag 4: its size 34.0 mm disagrees with the depth by +")
    assert "--tag-size 4=0.09" in w and '"tag_sizes": {"4": 0.09' in w   # the fix, with the size the depth says
    suggested = float(w.split("--tag-size 4=")[1].split()[0])
    assert suggested == pytest.approx(0.0955, rel=0.05)
    assert all(d.tag_size == 0.034 for f in tags for d in f if d.id == 4)


def test_the_depth_check_runs_in_the_tongs_state(visp):
    from studio.perception.tongs import tongs_state

    tags = _visp_tags(visp, None, 0.06)                                   # every board tag 37 % too small
    res = tongs_state(tags, TongsSettings(object_tags=[11]), np.eye(4), 30.0)
    named = [w for w in res.warnings if "disagrees with the depth" in w]
    assert len(named) >= 5 and all("--tag-size" in w for w in named)
