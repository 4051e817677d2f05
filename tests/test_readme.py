"""The README's Python example runs as written and gives what the README says."""

import re
from pathlib import Path

import numpy as np

README = (Path(__file__).resolve().parents[1] / "README.md").read_text()


def test_the_readme_python_example_runs(tmp_path, monkeypatch):
    block = re.search(r"## Python API\n\n```python\n(.*?)```", README, re.S).group(1)
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)
    result = ns["result"]
    assert result.status == "ok"
    assert np.allclose(result.series["theta_c"][-1], [1.5, 2.0, 1.0], rtol=5e-3)
    assert (tmp_path / "out" / "api" / "summary.json").exists()
    assert (tmp_path / "out" / "api" / "weights.png").exists()
