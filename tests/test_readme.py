"""The README's SMPL snippet runs as printed."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def _smpl_snippet() -> str:
    text = README.read_text()
    section = text[text.index("## The SMPL kernel on its own"):]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match, "README: no python block in 'The SMPL kernel on its own'"
    return match.group(1)


def test_readme_smpl_snippet_runs_and_matches_a_plain_call():
    snippet = _smpl_snippet()
    assert len(snippet.strip().splitlines()) <= 5, "the README promises the kernel in five lines"
    scope: dict = {}
    exec(compile(snippet, str(README), "exec"), scope)
    out, model, pose = scope["out"], scope["model"], scope["pose"]
    assert out.vertices.shape == (8, model.num_vertices, 3)
    assert out.joints.shape == (8, 24, 3)
    from egohmr_jax import smpl

    plain = smpl.forward(model, np.zeros(10, np.float32), pose[:, 1:], pose[:, 0])
    np.testing.assert_allclose(np.asarray(out.vertices), np.asarray(plain.vertices), atol=1e-5)
