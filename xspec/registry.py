"""Name -> implementation registries, filled by the modules that implement them.

A feature method or a registration pipeline is one file: the module defines its class and its
pydantic settings and registers both with a decorator. :meth:`Registry.entries` imports every
module of the registry's package first, so a new file needs no edit anywhere else.
"""

from __future__ import annotations

import importlib
import pkgutil
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from xspec.errors import UserError

T = TypeVar("T")


class Settings(BaseModel):
    """Base of an implementation's settings: unknown keys and non-finite numbers are errors."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class NoSettings(Settings):
    """The settings of an implementation that takes none."""


@dataclass(frozen=True)
class Entry(Generic[T]):
    """One registered implementation.

    Attributes:
        name: the name params.yaml and the command line use.
        factory: builds the implementation from its settings' fields (keyword arguments).
        settings: pydantic model of those fields (``extra="forbid"``).
        traits: what the users of the registry need to know without building it (e.g. a
            method's ``dense`` maps, a pipeline's need for them).
    """

    name: str
    factory: Callable[..., T]
    settings: type[BaseModel]
    traits: dict[str, Any] = field(default_factory=dict)

    def validate(self, options: dict[str, Any], strict: bool = False) -> BaseModel:
        """``options`` as this entry's settings; ValueError with pydantic's message.
        ``strict``: no coercion (a string is not taken for a number or a boolean)."""
        try:
            return self.settings.model_validate(options, strict=strict)
        except ValidationError as err:
            details = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or '(options)'}: {e['msg']}"
                for e in err.errors()
            )
            raise ValueError(f"{self.name}: bad options {sorted(options)}: {details}") from err


class Registry(Generic[T]):
    """Implementations of one interface by name.

    Args:
        what: the interface's name in messages ("feature method").
        package: the package whose modules register implementations (imported on first use).
    """

    def __init__(self, what: str, package: str) -> None:
        self.what = what
        self.package = package
        self._entries: dict[str, Entry[T]] = {}
        self._discovered = False

    def register(
        self, name: str, settings: type[BaseModel] = NoSettings, **traits: Any
    ) -> Callable[[Callable[..., T]], Callable[..., T]]:
        """Class decorator: register ``factory`` as ``name`` with its ``settings`` model."""

        def decorate(factory: Callable[..., T]) -> Callable[..., T]:
            old = self._entries.get(name)
            if old is not None and old.factory is not factory:
                raise ValueError(f"{self.what} {name!r} is registered twice")
            self._entries[name] = Entry(name, factory, settings, dict(traits))
            return factory

        return decorate

    def entries(self) -> dict[str, Entry[T]]:
        """Every registered implementation, after importing the package's modules once."""
        if not self._discovered:
            self._discovered = True
            package = importlib.import_module(self.package)
            for module in pkgutil.iter_modules(package.__path__):
                importlib.import_module(f"{self.package}.{module.name}")
        return self._entries

    def names(self) -> list[str]:
        return list(self.entries())

    def get(self, name: str) -> Entry[T]:
        """The entry ``name``; UserError listing the known names otherwise."""
        entries = self.entries()
        if name not in entries:
            raise UserError(f"unknown {self.what} {name!r}; known: {', '.join(entries)}")
        return entries[name]

    def build(self, name: str, options: dict[str, Any] | None = None, /, **context: Any) -> T:
        """Validate ``options`` against the entry's settings and build it (``name`` and
        ``options`` are positional-only, so a context argument may be called ``name``).

        Only the options given are passed (the factory's defaults stand for the others), plus
        ``context``: arguments that come from elsewhere than the options (a checkpoint path).

        Raises:
            UserError: an unknown name or bad options (the message names both).
        """
        entry = self.get(name)
        try:
            settings = entry.validate(dict(options or {}))
        except ValueError as err:
            raise UserError(str(err)) from err
        return entry.factory(**context, **settings.model_dump(exclude_unset=True))
