"""A registry of named records (control laws, metrics), importable without JAX.

Every extension point of the project is a registry: a record is registered once, under its
name, and everything that lists the choices (config schema, store schema, CLI help, docs)
reads them from here. An unknown name is an error that lists the choices, never a fallback.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import Generic, Protocol, TypeVar

__all__ = ["Registry", "UnknownNameError"]


class Named(Protocol):
    @property
    def name(self) -> str: ...


T = TypeVar("T", bound=Named)


class UnknownNameError(KeyError):
    """A name that no record of a registry has; the message lists the registered names."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class Registry(Mapping[str, T], Generic[T]):
    """Registry(kind, check=None): records by name, in registration order.

    Parameters
    ----------
    kind : str
        What the records are ("control law", "metric"), for error messages.
    check : callable, optional
        ``check(record, registry)`` raises ValueError for a record that cannot join (for
        example a gain whose units disagree with the same gain of another law).
    """

    def __init__(self, kind: str, check: Callable[[T, Registry[T]], None] | None = None):
        self.kind = kind
        self._records: dict[str, T] = {}
        self._check = check

    def register(self, record: T, *, replace: bool = False) -> T:
        """register(record, *, replace=False) -> record.

        Raises
        ------
        ValueError
            A record of that name exists and ``replace`` is false, or ``check`` refuses it.
        """
        name = record.name
        if not isinstance(name, str) or not name.isidentifier():
            raise ValueError(f"{self.kind} name {name!r} must be a Python identifier")
        old = self._records.get(name)
        if old is not None and old != record and not replace:
            raise ValueError(
                f"a {self.kind} named {name!r} is registered already; pass replace=True to "
                "replace it, or choose another name"
            )
        if self._check is not None:
            others = Registry(self.kind)
            others._records = {k: v for k, v in self._records.items() if k != name}
            self._check(record, others)
        self._records[name] = record
        return record

    def unregister(self, name: str) -> T:
        """unregister(name) -> the removed record; UnknownNameError if there is none."""
        record = self[name]
        del self._records[name]
        return record

    def __getitem__(self, name: str) -> T:
        try:
            return self._records[name]
        except (KeyError, TypeError):
            raise UnknownNameError(
                f"unknown {self.kind} {name!r}; registered: {', '.join(self._records) or 'none'}"
            ) from None

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._records))

    def __len__(self) -> int:
        return len(self._records)

    def __repr__(self) -> str:
        return f"Registry({self.kind!r}: {', '.join(self._records)})"
