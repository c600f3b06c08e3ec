"""The ``digs`` mesher (woundview/neural_surface.py): torch-free default install, bad input, tiny fits.

The fits here are tiny (a 2×32 SIREN, 200 iterations, a 1 mm grid: a few seconds each); the accuracy of the
default settings is measured by ``woundview bench reconstruct --meshers digs`` (docs/reconstruction.md).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from woundview.errors import InputError, ReconstructionError

ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]

#: the test budget: a fit of the bowl in a few seconds that still reaches it (measured: RMS height error
#: 0.05 mm against the analytic bowl, 0.2 mm noise)
TINY = dict(
    iterations=200, hidden_layers=2, hidden_width=32, manifold_batch=1024, nonmanifold_batch=1024, grid_spacing_m=0.001
)


def _run_python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env={**__import__("os").environ, "PYTHONPATH": str(ROOT)},
    )


def test_default_paths_never_import_torch():
    """import woundview, the CLI's help, a reconstruct/measure configuration and another mesher: no torch."""
    r = _run_python("""
        import sys
        import numpy as np
        import woundview, woundview.meshing, woundview.pipeline.reconstruct, woundview.pipeline.measure
        from woundview.cli import main
        from woundview.meshing import mesh_points
        from woundview.pipeline.measure import MeasureConfig
        from woundview.pipeline.reconstruct import ReconstructConfig
        for args in (["--help"], ["reconstruct", "--help"], ["measure", "--help"]):
            try:
                main(args, standalone_mode=False)
            except SystemExit:
                pass
        MeasureConfig(reconstruct=ReconstructConfig(mesher="poisson"))
        rng = np.random.default_rng(0)
        P = np.c_[rng.uniform(-0.01, 0.01, (2000, 2)), np.full(2000, 0.4)]
        mesh_points(P, None, "bspline")
        print("torch" in sys.modules, "skimage" in sys.modules)
    """)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split()[-2:] == ["False", "False"], r.stdout


@pytest.mark.parametrize(
    "args",
    [
        ["reconstruct", "no-such-capture", "--out", "OUT", "--mesher", "digs"],
        ["measure", "no-such-capture", "--out", "OUT", "--mesher", "digs"],
        ["bench", "reconstruct", "--presets", "pis4", "--meshers", "digs", "--out", "OUT"],
    ],
)
def test_without_the_extra_digs_fails_with_one_line(args, tmp_path, monkeypatch):
    """torch blocked (sys.modules["torch"] = None, as when it is not installed): one line naming the extra."""
    from click.testing import CliRunner

    from woundview.cli import main

    monkeypatch.setitem(sys.modules, "torch", None)
    r = CliRunner().invoke(main, [a.replace("OUT", str(tmp_path / "out")) for a in args])
    assert r.exit_code == 1, (r.output, r.exception)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.output, r.stderr
    assert 'pip install -e ".[neural]"' in lines[0] and "digs" in lines[0], lines
    assert not (tmp_path / "out").exists()  # refused before anything was read or written


def test_without_the_extra_the_api_says_so(monkeypatch):
    from woundview.pipeline.reconstruct import ReconstructConfig

    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(InputError, match=r'pip install -e "\.\[neural\]"'):
        ReconstructConfig(mesher="digs")
    from woundview.meshing import mesh_points

    P = np.random.default_rng(0).uniform(-0.01, 0.01, (1000, 3))
    with pytest.raises(InputError, match="PyTorch"):
        mesh_points(P, None, "digs")


# --------------------------------------------------------------------------- with torch


def _bowl(n=20_000):
    from _measure_shapes import bowl_cloud

    P, C, _ = bowl_cloud(n=n, noise_m=0.0002, outliers=0.0)
    return P, C


def test_closed_form_gradient_and_laplacian_match_autograd():
    torch = pytest.importorskip("torch")
    from woundview.neural_surface import DiGSOptions, _field, _init_params

    layers, w, b, lin, _ = _init_params(torch, DiGSOptions(init_scale=1.0))
    net = (
        [(W.detach().double(), c.detach().double()) for W, c in layers],
        w.detach().double(),
        b.detach().double(),
        lin.detach().double(),
    )
    x = torch.rand(16, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 2 - 1
    x.requires_grad_(True)
    f, grad, lap = _field(torch, net, x, 30.0, True)
    g = torch.autograd.grad(f.sum(), x, create_graph=True)[0]
    lap_autograd = sum(torch.autograd.grad(g[:, k].sum(), x, retain_graph=True)[0][:, k] for k in range(3))
    assert torch.allclose(grad, g, atol=1e-10) and torch.allclose(lap, lap_autograd, atol=1e-8)
    assert lap.abs().max() > 1  # a real second derivative (ω₀ = 30), not a trivially zero one


def test_bad_clouds_are_refused_before_fitting():
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from woundview.meshing import mesh_points
    from woundview.neural_surface import DiGSOptions

    P, C = _bowl(2000)
    with pytest.raises(ReconstructionError, match="need at least 500"):
        mesh_points(P[:300], C[:300], "digs", options=DiGSOptions(**TINY))
    rng = np.random.default_rng(1)
    line = np.c_[rng.uniform(-0.02, 0.02, 3000), rng.uniform(-0.001, 0.001, 3000), np.full(3000, 0.4)]
    with pytest.raises(ReconstructionError, match="not a surface"):
        mesh_points(line, None, "digs", options=DiGSOptions(**TINY))
    with pytest.raises(InputError, match="iterations"):
        DiGSOptions(iterations=0)


def test_a_diverging_fit_is_an_error_not_a_mesh():
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from woundview.meshing import mesh_points
    from woundview.neural_surface import DiGSOptions

    P, C = _bowl(5000)
    with pytest.raises(ReconstructionError, match="diverged"):
        mesh_points(
            P,
            C,
            "digs",
            options=DiGSOptions(**{**TINY, "iterations": 60, "learning_rate": 5.0, "final_learning_rate": 5.0}),
        )


def test_ctrl_c_during_the_fit_stops_it_with_where():
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from woundview.meshing import mesh_points
    from woundview.neural_surface import DiGSInterrupted, DiGSOptions

    P, C = _bowl(5000)
    heard = []

    def progress(msg, frac):
        heard.append((msg, frac))
        if len(heard) == 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt, match="interrupted at iteration") as exc:
        mesh_points(P, C, "digs", options=DiGSOptions(**TINY), progress=progress)
    assert isinstance(exc.value, DiGSInterrupted)
    assert all(m.startswith("DiGS fit ") and ", loss " in m for m, _ in heard)  # iteration and loss


def test_ctrl_c_in_the_cli_writes_no_mesh(tmp_path, monkeypatch):
    """reconstruct interrupted in its DiGS fit: 'interrupted: …' on one line, exit 130, no mesh.ply."""
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from click.testing import CliRunner

    import woundview.pipeline.reconstruct as pr
    import woundview.sources as sources
    from woundview.cli import main
    from woundview.meshing import mesh_points

    def reconstruction(capture, config=None, *, masks=None, progress=None):
        # the stages before meshing stood in: what is tested is the interrupt in the fit and what the CLI does
        P = np.c_[np.random.default_rng(0).uniform(-0.02, 0.02, (3000, 2)), np.full(3000, 0.4)]
        heard = []

        def stop(msg, f):
            heard.append(msg)
            if msg.startswith("DiGS fit "):  # Ctrl-C during the fit, at its first report
                raise KeyboardInterrupt

        mesh_points(P, None, config.mesher, options=config.digs, progress=stop)
        raise AssertionError("not interrupted")

    monkeypatch.setattr(pr, "run_reconstruction", reconstruction)
    monkeypatch.setattr(sources, "read_capture", lambda *a, **k: object())
    out = tmp_path / "out"
    r = CliRunner().invoke(main, ["reconstruct", "cap", "--out", str(out), "--mesher", "digs"])
    assert r.exit_code == 130, (r.output, r.exception)
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith("interrupted: DiGS fit interrupted at iteration"), r.stderr
    assert "Traceback" not in r.output
    assert not (out / "mesh.ply").exists()


def test_tiny_fit_is_deterministic_and_reports_its_residual():
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from woundview.meshing import mesh_points
    from woundview.neural_surface import DiGSOptions

    P, C = _bowl(8000)
    opts = DiGSOptions(**{**TINY, "iterations": 80})
    a = mesh_points(P, C, "digs", options=opts)
    b = mesh_points(P, C, "digs", options=opts)
    assert np.array_equal(a.mesh.vertices_m, b.mesh.vertices_m) and np.array_equal(a.mesh.faces, b.mesh.faces)
    assert a.fit_residual_m == b.fit_residual_m
    # the residual is the data's distance to the surface: between the noise (0.2 mm) and a few times it
    assert 0.0001 < a.fit_residual_m < 0.001


def test_measurements_from_a_digs_mesh_go_through_the_same_quality_rules():
    pytest.importorskip("torch")
    pytest.importorskip("skimage")
    from woundview.measure import MeasurementConfig, measure_wound
    from woundview.meshing import mesh_points
    from woundview.neural_surface import DiGSOptions

    P, C = _bowl()
    outs = {}
    for method, opts in (("bspline", None), ("digs", DiGSOptions(**TINY))):
        res = mesh_points(P, C, method, options=opts)
        m = res.mesh
        c = m.vertices_m[m.faces].mean(axis=1)
        labels = np.hypot(c[:, 0], c[:, 1]) < 0.015
        outs[method] = (
            res,
            measure_wound(m, labels, fit_residual_m=res.fit_residual_m, surface_sigma_m=res.fit_residual_m),
        )
    qb, qd = (outs[k][1].measurements.quality for k in ("bspline", "digs"))
    assert set(qd.to_dict()) == set(qb.to_dict()) and set(qd.by_measure) == set(qb.by_measure)
    assert qd.status == qb.status == "ok", (qd.reasons, qb.reasons)
    # the same area within a few per cent (the bowl inside 15 mm: both meshers measure one surface)
    ab, ad = (outs[k][1].measurements.area_mm2 for k in ("bspline", "digs"))
    assert abs(ad / ab - 1) < 0.03, (ab, ad)
    # the fit-residual rule reads DiGS's residual like the B-spline's
    res, _ = outs["digs"]
    limit = MeasurementConfig().fit_residual_limit_m
    m = res.mesh
    c = m.vertices_m[m.faces].mean(axis=1)
    noisy = measure_wound(m, np.hypot(c[:, 0], c[:, 1]) < 0.015, fit_residual_m=2 * limit)
    assert any("surface-fit residual high" in r for r in noisy.measurements.quality.reasons)


def test_the_app_offers_digs_only_with_its_extra(monkeypatch):
    from woundview.ui.pipeline import mesher_choices

    monkeypatch.setitem(sys.modules, "torch", None)
    assert list(mesher_choices().values()) == ["bspline"]
    monkeypatch.undo()
    if not __import__("woundview.neural_surface").neural_surface.neural_available():
        pytest.skip("the neural extra is not installed")
    choices = mesher_choices()
    assert list(choices.values()) == ["bspline", "digs"]
    assert any("min" in label for label, m in choices.items() if m == "digs")  # the label states the time
