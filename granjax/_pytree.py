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


def batch_of_one(tree):
    """A pytree with a leading batch axis of length one."""
    return jax.tree_util.tree_map(lambda x: x[None], tree)


def first_member(tree):
    """Member 0 of a stacked pytree (the scene of a batch of one)."""
    return jax.tree_util.tree_map(lambda x: x[0], tree)
