"""Offscreen pictures and videos (cjik.sim.render, ``cjik render``): headless, on the OpenGL
backend cjik.sim.render picks (EGL with Mesa's software driver when there is no GPU)."""

from __future__ import annotations

import argparse
import sys

import numpy as np
import pytest

import cjik

pytest.importorskip("mujoco")

from cjik.experiments.build import build_loop  # noqa: E402
from cjik.sim import render  # noqa: E402

pytestmark = pytest.mark.usefixtures("offscreen_gl")

W, H = 160, 120
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def loop():
    return build_loop(cjik.load_task("paper_sine_x"), mode="kinematic", duration=0.5)


@pytest.fixture(scope="module")
def log(loop):
    return loop.run()


@pytest.fixture(scope="module")
def pictures(loop):
    with render.SceneRenderer(loop.scene, W, H, link=loop.constraint) as r:
        return {view: r.render(loop.q0, view) for view in render.VIEWS}


def _assert_picture(image: np.ndarray) -> None:
    assert image.shape == (H, W, 3) and image.dtype == np.uint8
    assert image.std() > 15.0  # not blank
    colours = np.unique(image.reshape(-1, 3), axis=0)
    assert len(colours) > 50  # not a few flat colours


def test_both_views_are_pictures_and_differ(pictures):
    for image in pictures.values():
        _assert_picture(image)
    scene, opening = pictures["scene"], pictures["opening"]
    assert np.abs(scene.astype(int) - opening.astype(int)).mean() > 20.0


def test_render_scene_from_a_log_and_from_mjcf(loop, log, pictures):
    image = render.render_scene(log, log.q[0], "opening", W, H)
    _assert_picture(image)
    # the log carries the insertion frame: the same picture as the scene with link=
    assert np.abs(image.astype(int) - pictures["opening"].astype(int)).mean() < 2.0
    plain = render.render_scene(loop.scene.xml, loop.q0, "scene", W, H)
    _assert_picture(plain)


def test_axis_distance_and_tilt_at_the_start(loop):
    with render.SceneRenderer(loop.scene, W, H, link=loop.constraint) as r:
        r.set_q(loop.q0)
        assert r.axis_distance() < 1e-5  # [m] the opening is centred on F_r at q0
        assert r.link_tilt() < 1e-3  # [deg] the plate is perpendicular to the link at q0
        o, axes = r.opening()
        # the MJCF text keeps 6 significant digits
        np.testing.assert_allclose(o, loop.scene.opening_centre, atol=1e-5)
        np.testing.assert_allclose(axes, loop.scene.plate_axes, atol=1e-5)


def test_bad_view_and_q(loop):
    with render.SceneRenderer(loop.scene, W, H) as r:
        with pytest.raises(cjik.InvalidInputError, match="valid views"):
            r.render(loop.q0, "top")
        with pytest.raises(cjik.InvalidInputError, match="finite joint positions"):
            r.render(np.zeros(3))
    with pytest.raises(cjik.InvalidInputError, match="width"):
        render.render_scene(loop.scene, loop.q0, "scene", 8, H)


def test_save_png(tmp_path, pictures):
    path = render.save_png(pictures["scene"], tmp_path / "sub" / "scene.png")
    assert path.read_bytes()[:8] == PNG


def test_video_is_an_mp4(tmp_path, log):
    path = render.video(log, tmp_path / "run.mp4", view="scene", width=W, height=H, frames=10)
    data = path.read_bytes()
    assert data[4:8] == b"ftyp"  # an ISO base media (MP4) file starts with its ftyp box
    assert 2_000 < len(data) < 2_000_000


def test_video_rejects_odd_sizes(tmp_path, log):
    with pytest.raises(cjik.InvalidInputError, match="even"):
        render.video(log, tmp_path / "run.mp4", width=161, height=H, frames=2)


def test_video_without_the_encoder(tmp_path, log, monkeypatch):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # import fails
    with pytest.raises(cjik.MissingExtraError, match=r"cjik\[sim\]"):
        render.video(log, tmp_path / "run.mp4", width=W, height=H, frames=2)


def test_no_opengl_is_one_clear_error(loop, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("Failed to initialize OpenGL")

    monkeypatch.setattr(render.mujoco, "Renderer", broken)
    monkeypatch.setenv("MUJOCO_GL", "egl")
    with pytest.raises(render.RenderError, match="apt-get install libegl1"):
        render.render_scene(loop.scene, loop.q0, "scene", W, H)


def test_gl_backend_honours_mujoco_gl(monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "OSMesa")
    assert render.gl_backend() == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    assert render.gl_backend() == ("egl" if sys.platform.startswith("linux") else "")


def test_cli_writes_the_pictures(tmp_path, capsys):
    from cjik.cli import render as command

    p = argparse.ArgumentParser()
    command.add_arguments(p)
    args = p.parse_args(
        ["paper_sine_x", "--out", str(tmp_path), "--width", str(W), "--height", str(H)]
    )
    assert command.execute(args) == 0
    for name in ("scene.png", "opening.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG
    assert "opening.png" in capsys.readouterr().out


def test_cli_figures(tmp_path):
    from cjik.cli.render import FIGURES, render_task

    written = render_task("paper_sine_x", tmp_path, width=W, height=H, figures=True, duration=2.0)
    names = [p.name for p in written]
    assert names == ["scene.png", "opening.png", "opening_tilted.png", *FIGURES]
    for p in written:
        assert p.read_bytes()[:8] == PNG
