"""Code generation: spec (what), printer (how one SX Function reads in C), render (templates)."""
from .render import compare_trees, render_variant, write_tree
from .spec import GenSpec, build_spec

__all__ = ["build_spec", "GenSpec", "render_variant", "write_tree", "compare_trees"]
