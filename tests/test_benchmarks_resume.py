"""`python -m benchmarks` keeps each finished section of a full run (`results.partial.json`)
so that a failure late in its hour and a half loses nothing before it, and `--resume`
runs only the sections still missing. The sections themselves are stubbed here: the
test is of the run's bookkeeping, not of any measurement."""

from __future__ import annotations

import json

import pytest

from benchmarks import __main__ as bm


class Boom(RuntimeError):
    pass


def _stub(monkeypatch, calls, fail=None):
    """Every section's measurement replaced by one that records its call and returns
    a marker (or raises for the section named `fail`)."""
    def make(name, value):
        def f(*args, **kwargs):
            calls.append(name)
            if name == fail:
                raise Boom(name)
            return value
        return f

    monkeypatch.setattr(bm, "bench_rollout", make("rollout", ({"default joint": {"ms": 1.0, "steps": 3}}, [0.0])))
    for name in ("bench_scipy", "bench_scipy_gradient", "bench_scipy_batch", "bench_gradient", "bench_compile",
                 "bench_batch_eval_settings"):
        monkeypatch.setattr(bm, name, make(name, {"stub": name}))
    monkeypatch.setattr(bm, "bench_batch", make("bench_batch", {}))
    monkeypatch.setattr(bm, "_float32_error", make("_float32_error", {}))
    monkeypatch.setattr(bm.wp, "measure", make("work_precision", {}))
    monkeypatch.setattr(bm, "bench_batch_accurate", make("bench_batch_accurate", {}))
    monkeypatch.setattr(bm, "bench_gradient_accurate", make("bench_gradient_accurate", {}))
    monkeypatch.setattr(bm.beng, "bench_accurate_batch", make("batch_engine", {}))
    monkeypatch.setattr(bm.gr, "bench_tuner", make("tuner", {}))
    monkeypatch.setattr(bm.gr, "bench_identify_jacobian", make("identify_jacobian", {}))
    monkeypatch.setattr(bm.xf, "bench_xla_flags", make("xla_flags", {}))
    monkeypatch.setattr(bm.bc, "bench_cores", make("cores", {}))
    monkeypatch.setattr(bm, "bench_batch_eval", make("batch_eval", {}))
    monkeypatch.setattr(bm.bi, "bench_identify", make("identify", {}))
    monkeypatch.setattr(bm, "summarise", lambda r: {"sections": sorted(k for k in r if k not in ("quick", "date", "machine"))})
    monkeypatch.setattr(bm, "_write", lambda out, r: (out / "results.json").write_text(json.dumps(r)))


def test_a_failed_full_run_keeps_its_sections_and_resume_runs_the_rest(tmp_path, monkeypatch):
    calls: list[str] = []
    _stub(monkeypatch, calls, fail="cores")
    with pytest.raises(Boom):
        bm.main(["--quick", "--out", str(tmp_path)])
    partial = json.loads((tmp_path / bm.PARTIAL).read_text())
    assert partial["_sections"] == ["rollout", "scipy", "batch", "work against precision", "batch engine", "gradient",
                                    "tuner gradient", "compile", "XLA flags"]
    assert "xla_flags" in partial and "cores" not in partial
    assert not (tmp_path / "results.json").exists()

    calls.clear()
    _stub(monkeypatch, calls)
    bm.main(["--quick", "--out", str(tmp_path), "--resume"])
    assert calls[0] == "cores" and "rollout" not in calls and "work_precision" not in calls
    assert calls == ["cores", "batch_eval", "bench_batch_eval_settings", "identify"]
    done = json.loads((tmp_path / "results.json").read_text())
    assert "_sections" not in done and {"cores", "batch_eval", "identify", "xla_flags", "rollout"} <= set(done)
    assert not (tmp_path / bm.PARTIAL).exists()  # removed once results.json is written


def test_resume_refuses_without_a_partial_run_or_from_another_mode(tmp_path, monkeypatch, capsys):
    _stub(monkeypatch, [])
    with pytest.raises(SystemExit):
        bm.main(["--quick", "--out", str(tmp_path), "--resume"])
    assert "there is none" in capsys.readouterr().err
    (tmp_path / bm.PARTIAL).write_text(json.dumps({"quick": False, "_sections": []}))
    with pytest.raises(SystemExit):
        bm.main(["--quick", "--out", str(tmp_path), "--resume"])
    assert "resume it the same way" in capsys.readouterr().err
