"""
The files a saved model names (a dataset path or Minari id, a collection model's zip): a zip from a stranger could
point anywhere, so a loaded model opens them only if the caller gives them again, and un-pickles nothing unless the
caller says so again.
"""

from collections.abc import Mapping
from pathlib import Path
from typing import Any, ClassVar, TypeVar

from stable_baselines3.common.base_class import BaseAlgorithm

SelfOpensOnlyGivenFiles = TypeVar("SelfOpensOnlyGivenFiles", bound="OpensOnlyGivenFiles")


class OpensOnlyGivenFiles(BaseAlgorithm):
    """
    A mixin, before the algorithm in its bases (as :class:`~sb3_course.common.random_state.SavesRandomState`): after
    ``load()`` (or ``sb3_course.safe_load``, which calls :meth:`_after_load`), the ``file_fields`` that only the zip
    gave are refused by :meth:`require_given`, and the ``trust_fields`` are False unless given again (they are never
    saved).
    """

    #: the attributes that may name a file to open
    file_fields: ClassVar[tuple[str, ...]] = ()
    #: the flags that let the model un-pickle the files it opens: never read from a zip
    trust_fields: ClassVar[tuple[str, ...]] = ()
    #: the ``file_fields`` of a loaded model that only its zip gave (set by :meth:`_after_load`)
    _files_named_in_zip: frozenset[str] = frozenset()

    @classmethod
    def load(cls: type[SelfOpensOnlyGivenFiles], path: Any, *args: Any, **kwargs: Any) -> SelfOpensOnlyGivenFiles:
        """``BaseAlgorithm.load``; the files its zip names are opened only if given again."""
        model = super().load(path, *args, **kwargs)
        model._after_load({**(kwargs.get("custom_objects") or {}), **kwargs})
        return model

    def _after_load(self, given: Mapping[str, Any]) -> None:
        """
        After ``load`` / ``sb3_course.safe_load``: trust what the caller gives again, not what the zip says.

        :param given: the keyword arguments and custom objects of the load
        """
        for name in self.trust_fields:
            setattr(self, name, bool(given.get(name, False)))
        named = {name: getattr(self, name, None) for name in self.file_fields if name not in given}
        self._files_named_in_zip = frozenset(name for name, value in named.items() if self._names_file(name, value))

    def _names_file(self, name: str, value: Any) -> bool:
        """:return: whether ``value`` of the field ``name`` is the name of a file (a path, a dataset id)"""
        return isinstance(value, (str, Path))

    def require_given(self, name: str) -> None:
        """:raises ValueError: when the field ``name`` names a file that only the zip this model was loaded from gave"""
        if name in self._files_named_in_zip:
            value = str(getattr(self, name))
            trust = "".join(f", {flag}=True" for flag in self.trust_fields) if value.endswith(".pkl") else ""
            raise ValueError(
                f"This model was loaded from a zip that names the {name} {value!r}; a loaded model opens no file named "
                f"inside its zip: if you trust it, give it again: {type(self).__name__}.load(path, {name}={value!r}{trust})"
            )

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), *self.trust_fields, "_files_named_in_zip"]
