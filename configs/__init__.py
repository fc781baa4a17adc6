"""Typed configs: every paper hyper-parameter lives once, here, with the table it comes from."""

from configs.overrides import apply_overrides, parse_set_args, set_field

__all__ = ["apply_overrides", "parse_set_args", "set_field"]
