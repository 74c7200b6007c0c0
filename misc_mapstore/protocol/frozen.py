"""``fast_init``: a quicker ``__init__`` for frozen slots dataclasses on the hot path.

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__`` (its own
``__setattr__`` refuses), about twice the cost of a plain class.  ``fast_init`` replaces it by one with
the same signature and defaults that fills the fields as a plain slots class would: the instance is
turned for that moment into a twin class with the same slots and no ``__setattr__`` of its own (one
``__class__`` assignment there and one back), and its fields are stored as plain attributes.  The
instance is as frozen, equal and hashable as before (the twin never escapes ``__init__``).  A
subclass's instance, or a class whose layout has no such twin (slots inherited from a base), has each
field stored through its slot's member descriptor instead.  Messages and decisions are built once per
robot per tick, so this is a measurable share of a tick.
"""

from __future__ import annotations

import dataclasses


def _twin(cls: type) -> type | None:
    """A plain class with ``cls``'s slots that an instance of ``cls`` can be turned into and back, or None."""
    if cls.__bases__ != (object,):
        return None
    twin = type(f"_{cls.__name__}Fill", (), {"__slots__": tuple(cls.__slots__), "__module__": cls.__module__})
    try:
        probe = object.__new__(cls)
        object.__setattr__(probe, "__class__", twin)
        object.__setattr__(probe, "__class__", cls)
    except TypeError:  # layouts differ
        return None
    return twin


def fast_init(cls: type) -> type:
    """Give the frozen slots dataclass ``cls`` a faster ``__init__`` (same signature); returns ``cls``."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen or not hasattr(cls, "__slots__"):
        raise TypeError(f"{cls.__name__}: fast_init needs a frozen dataclass with slots")
    if hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: fast_init does not run __post_init__")
    ns: dict = {"_cls": cls, "_set": object.__setattr__}
    args, by_slot, plain = [], [], []
    for i, f in enumerate(dataclasses.fields(cls)):
        if not f.init or f.kw_only or f.default_factory is not dataclasses.MISSING:
            raise TypeError(f"{cls.__name__}.{f.name}: fast_init takes plain positional fields only")
        if f.default is dataclasses.MISSING:
            args.append(f.name)
        else:
            ns[f"_d{i}"] = f.default
            args.append(f"{f.name}=_d{i}")
        ns[f"_s{i}"] = getattr(cls, f.name).__set__
        by_slot.append(f"_s{i}(self, {f.name})")
        plain.append(f"self.{f.name} = {f.name}")
    twin = _twin(cls)
    lines = [f"def __init__(self, {', '.join(args)}):"]
    if twin is not None and plain:
        ns["_fill"] = twin
        lines += ["    if type(self) is _cls:", '        _set(self, "__class__", _fill)']
        lines += [f"        {s}" for s in plain]
        lines += ['        _set(self, "__class__", _cls)', "        return"]
    lines += [f"    {s}" for s in by_slot] or ["    pass"]
    exec("\n".join(lines) + "\n", ns)  # noqa: S102 - generated from the class's own field names
    init = ns["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__module__ = cls.__module__
    cls.__init__ = init
    return cls
