"""bin/profile_step.py: the compiled program's fusions are read with their shapes and op_names."""

import importlib.util
from pathlib import Path

import jax
import jax.numpy as jnp

_SCRIPT = Path(__file__).resolve().parents[1] / "bin" / "profile_step.py"


def _module():
    spec = importlib.util.spec_from_file_location("profile_step", _SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fusion_table_names_every_instruction_with_its_shape_and_layer():
    def layer(x, w):
        return jnp.tanh(x @ w).sum(axis=0)

    compiled = jax.jit(layer).lower(jnp.ones((8, 16)), jnp.ones((16, 4))).compile()
    table = _module().fusion_table(compiled.as_text())
    shapes = {shape for shape, _ in table.values()}
    assert any(shape.startswith("f32[4]") for shape in shapes)  # the result
    named = {op_name for _, op_name in table.values()}
    assert {"jit(layer)/dot_general", "jit(layer)/tanh", "jit(layer)/reduce_sum"} <= named
