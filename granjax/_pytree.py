"""A frozen dataclass that is also a JAX pytree (array fields are leaves)."""
from __future__ import annotations

import dataclasses

import jax


def pytree_dataclass(cls):
    """Freeze ``cls`` as a dataclass and register every field as a pytree leaf.

    Adds ``.replace(**changes)``, as jax-md's dataclasses do.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    jax.tree_util.register_dataclass(cls, data_fields=names, meta_fields=[])

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    cls.replace = replace
    return cls
