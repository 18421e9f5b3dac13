"""Name -> implementation registries, known without importing the implementations.

A feature method or a registration pipeline is one module that defines its class and registers
it with a decorator, with its pydantic settings. The registry's own module *declares* its
package's entries (name, implementing module, settings, traits; :meth:`Registry.declare`), so
that validating params (a name, its options, its traits) imports no implementation (torch,
OpenCV, XFeat): a module is imported when its entry is first built (:meth:`Registry.factory`).
A name that is not declared (a new module, not yet in the declarations) is found the old way:
:meth:`Registry.entries` imports every module of the package once, so a new file still needs
no edit anywhere else; declaring it only makes its validation cheap.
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
    """One implementation, declared or registered.

    Attributes:
        name: the name params.yaml and the command line use.
        module: the module that implements it (its class registers itself on import).
        settings: pydantic model of its fields (``extra="forbid"``).
        traits: what the users of the registry need to know without building it (e.g. a
            method's ``dense`` maps, a pipeline's need for them).
    """

    name: str
    module: str
    settings: type[BaseModel]
    traits: dict[str, Any] = field(default_factory=dict)
    registry: Registry[T] | None = field(default=None, repr=False, compare=False)

    @property
    def factory(self) -> Callable[..., T]:
        """Builds the implementation from its settings' fields (keyword arguments); imports
        ``module`` the first time."""
        if self.registry is None:
            raise LookupError(f"{self.name!r} belongs to no registry")
        return self.registry.factory(self.name)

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
        package: the package whose modules register implementations (imported, all of them,
            only when a name that is not declared is asked for, or every name).
    """

    def __init__(self, what: str, package: str) -> None:
        self.what = what
        self.package = package
        self._entries: dict[str, Entry[T]] = {}
        self._factories: dict[str, Callable[..., T]] = {}
        self._discovered = False

    def declare(
        self, name: str, module: str, settings: type[BaseModel] = NoSettings, **traits: Any
    ) -> None:
        """Make ``name`` known without importing ``module``, which must register it with the
        same ``settings`` and ``traits`` (checked when it does)."""
        if name in self._entries:
            raise ValueError(f"{self.what} {name!r} is declared twice")
        self._entries[name] = Entry(name, module, settings, dict(traits), self)

    def register(
        self, name: str, settings: type[BaseModel] = NoSettings, **traits: Any
    ) -> Callable[[Callable[..., T]], Callable[..., T]]:
        """Class decorator: register ``factory`` as ``name`` with its ``settings`` model.

        Raises:
            ValueError: ``name`` registered twice, or unlike its declaration (another module,
                settings model or traits).
        """

        def decorate(factory: Callable[..., T]) -> Callable[..., T]:
            old = self._factories.get(name)
            if old is not None and old is not factory:
                raise ValueError(f"{self.what} {name!r} is registered twice")
            module = factory.__module__
            entry = self._entries.get(name)
            if entry is None:
                self._entries[name] = Entry(name, module, settings, dict(traits), self)
            elif (entry.module, entry.settings, entry.traits) != (module, settings, traits):
                raise ValueError(
                    f"{self.what} {name!r}: registered by {module} with {settings.__name__} and "
                    f"traits {traits}, declared in {entry.module} with {entry.settings.__name__} "
                    f"and traits {entry.traits}"
                )
            self._factories[name] = factory
            return factory

        return decorate

    def entries(self) -> dict[str, Entry[T]]:
        """Every implementation, after importing the package's modules once (so that a module
        whose entry is not declared registers it)."""
        if not self._discovered:
            self._discovered = True
            package = importlib.import_module(self.package)
            for module in pkgutil.iter_modules(package.__path__):
                importlib.import_module(f"{self.package}.{module.name}")
        return self._entries

    def names(self) -> list[str]:
        """Every name (imports the package's modules: see :meth:`knows` for a cheap test)."""
        return list(self.entries())

    def knows(self, name: str) -> bool:
        """Whether ``name`` is an implementation; imports nothing when it is declared."""
        return name in self._entries or name in self.entries()

    def get(self, name: str) -> Entry[T]:
        """The entry ``name`` (no import when it is declared); UserError listing the known
        names otherwise."""
        if not self.knows(name):
            raise UserError(f"unknown {self.what} {name!r}; known: {', '.join(self.names())}")
        return self._entries[name]

    def factory(self, name: str) -> Callable[..., T]:
        """What builds ``name``: its class, registered when its module is imported (here, the
        first time)."""
        entry = self.get(name)
        if name not in self._factories:
            importlib.import_module(entry.module)
        if name not in self._factories:
            raise LookupError(f"{entry.module} does not register the {self.what} {name!r}")
        return self._factories[name]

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
        return self.factory(name)(**context, **settings.model_dump(exclude_unset=True))
