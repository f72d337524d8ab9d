"""The package as a user installs it: a wheel (``pip install .``, not editable) in a fresh
virtualenv, and its console script ``transformer-dmpc`` run from an empty directory."""

from __future__ import annotations

import os
import site
import subprocess
import sys
import sysconfig

from e2e import ROOT, free_port


def sh(cmd, cwd, timeout=300, env=None) -> subprocess.CompletedProcess:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)
    assert p.returncode == 0, (cmd, p.stdout[-2000:], p.stderr[-3000:])
    return p


def test_a_wheel_in_a_fresh_virtualenv_runs_from_an_empty_directory(tmp_path):
    """The wheel built from the checkout, installed without the checkout on the path (its
    dependencies from this environment, read as plain paths: no editable hook of the
    checkout comes along); then ``transformer-dmpc --version`` and ``transformer-dmpc run
    --duration 5`` in an empty directory write the run there, and nothing under the
    installed package."""
    wheels, venv, work = tmp_path / "wheels", tmp_path / "venv", tmp_path / "work"
    work.mkdir()
    sh([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q",
        "-w", str(wheels), str(ROOT)], tmp_path)  # fmt: skip
    sh([sys.executable, "-m", "venv", str(venv)], tmp_path)
    vpy = venv / "bin" / "python"
    purelib = sh([str(vpy), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                 tmp_path).stdout.strip()  # fmt: skip
    deps = [sysconfig.get_path("purelib"), *site.getsitepackages()]
    with open(
        os.path.join(purelib, "dmpc_test_deps.pth"), "w"
    ) as fh:  # plain lines: no .pth of this environment is run
        fh.write("\n".join(dict.fromkeys(deps)) + "\n")
    wheel = next(wheels.glob("transformer_dmpc-*.whl"))
    # (--ignore-installed: the editable install is on the deps path; never touch it)
    sh(
        [str(vpy), "-m", "pip", "install", "--no-deps", "--ignore-installed", "-q", str(wheel)],
        tmp_path,
    )
    exe = venv / "bin" / "transformer-dmpc"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    assert "transformer-dmpc 0.1" in sh([str(exe), "--version"], work, env=env).stdout
    where = sh([str(vpy), "-c", "import supervisor; print(supervisor.__file__)"], work, env=env)
    assert str(ROOT) not in where.stdout, where.stdout  # the installed copy, not the checkout
    sh([str(exe), "run", "--duration", "5", "--quiet", "--listen",
        f"tcp/127.0.0.1:{free_port()}"], work, env=env)  # fmt: skip
    runs = list((work / "runs").iterdir())
    assert len(runs) == 1
    assert {"run.mcap", "summary.json", "run.toml"} <= {p.name for p in runs[0].iterdir()}
    assert not any(p.name == "runs" for p in (venv / "lib").glob("python*/site-packages/*"))
