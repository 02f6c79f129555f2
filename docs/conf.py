"""
Sphinx configuration of the sb3-course docs site (``make docs``), after SB3's and sb3-contrib's: the Read the Docs
theme, MyST for the Markdown pages (the README's guide, docs/algorithms, compare, benchmarks), and the API reference
from the ``:param:`` docstrings with autodoc.

The build runs nitpicky with warnings as errors (``make docs``: ``-W --keep-going``), so an internal reference that
does not resolve fails it. The machine reaches no documentation site, so there is no intersphinx: the names of the
libraries we build on (torch, gymnasium, SB3, ...) are accepted unlinked (``nitpick_ignore_regex``).
"""

import inspect
import typing
from pathlib import Path
from typing import Any, Literal

from docutils import nodes
from sphinx import addnodes
from sphinx.transforms.post_transforms import SphinxPostTransform
from sphinx.util.typing import stringify_annotation

from sb3_course import __version__

project = "sb3-course"
author = "sb3-course contributors"
copyright = "sb3-course contributors"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.viewcode",
    "myst_parser",
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
exclude_patterns = ["_build"]

# MyST: the pages link to each other's headings (docs/benchmarks.md#fitted-q-iteration), down to level 4
myst_heading_anchors = 4

# every internal reference must resolve (make docs adds -W: a warning fails the build)
nitpicky = True
nitpick_ignore_regex = [
    # the libraries underneath and the standard library, documented on their own sites (no intersphinx: no network)
    (
        r"py:.*",
        r"(th|torch|np|numpy|gym|gymnasium|spaces|stable_baselines3|sb3_contrib|rl_zoo3|optuna|minari|ray|pd|pandas"
        r"|matplotlib|collections|pathlib|typing|os|io|enum|argparse|contextlib)(\..*)?",
    ),
    # names that annotations hold as strings: SB3's GymEnv alias ("VecEnv"), matplotlib's under TYPE_CHECKING
    (r"py:.*", r"(VecEnv|Axes|Figure)"),
    # the ``Self...`` type variables of SB3's ``learn() -> SelfAlgo``
    (r"py:.*", r"sb3_course\..*\.Self\w+"),
    # the building blocks in sb3_course.common, the algorithms' own helpers and the launcher are not part of the
    # documented API: a docstring may name them, unlinked
    (r"py:.*", r"sb3_course\.(common|zoo|cli\w*|launcher|eval_limit|resume|tuning|plots)(\..*)?"),
    (r"py:.*", r"sb3_course\.(reinforce\.batch|compare\.(readers|stats|summary|report|executors|progress|cli))(\..*)?"),
    (r"py:.*", r"(EpisodeBuffer|EpisodeBatch|sync_normalization)"),
]

# `make docs`'s link check (the linkcheck builder) is of the links inside the site: the machine reaches no other
linkcheck_ignore = [r"https?://.*"]

autodoc_default_options = {
    "members": True,
    "member-order": "bysource",
    "show-inheritance": True,
}
# the class docstring holds the constructor's :param: list (SB3's style)
autoclass_content = "class"
# types go into the parameter list, beside each :param: description, as on SB3's site
autodoc_typehints = "description"
autodoc_typehints_description_target = "documented"
autodoc_preserve_defaults = True
# the methods we override show our docstring or none: the inherited ones are gymnasium's and torch's, for their sites
autodoc_inherit_docstrings = False

html_theme = "sphinx_rtd_theme"
html_title = f"sb3-course {__version__}"
html_static_path: list[str] = []
html_show_sourcelink = False


def _param_lines(docstring: str) -> list[str]:
    """The ``:param ...:`` fields of a docstring, each with its continuation lines."""
    lines = inspect.cleandoc(docstring).splitlines()
    fields: list[str] = []
    in_field = False
    for line in lines:
        if line.startswith(":param"):
            in_field = True
        elif not line.startswith(" "):
            in_field = False
        if in_field:
            fields.append(line)
    return fields


def inherit_parameters(app: Any, what: str, name: str, obj: Any, options: Any, lines: list[str]) -> None:
    """
    A class that takes its constructor from a base (QLearning, SARSA, ExpectedSARSA from TabularAlgorithm) and lists
    no parameter of its own shows the base's ``:param:`` list, so that its page lists what it takes.
    """
    if what != "class" or not isinstance(obj, type) or any(line.startswith(":param") for line in lines):
        return
    owner = next((base for base in obj.__mro__ if "__init__" in vars(base)), None)
    if owner is None or owner is obj or not owner.__module__.startswith("sb3_course"):
        return
    fields = _param_lines(owner.__doc__ or "")
    if fields:
        lines.extend(["", *fields])


def constructor_typehints(app: Any, what: str, name: str, obj: Any, *args: Any) -> None:
    """
    The parameter types of a class are those of its ``__init__``: Sphinx resolves them with ``get_type_hints`` of
    the class, where an attribute of the same name wins (``FQI.policy: FQIPolicy | CEMQPolicy`` for the argument
    ``policy: str | type[BasePolicy]``). Runs after autodoc recorded them, and records them again.
    """
    if what not in {"class", "exception"} or not isinstance(obj, type):
        return
    # Sphinx >= 8.2 keeps them in env.current_document, before in env.temp_data
    document = getattr(app.env, "current_document", None)
    recorded = document.autodoc_annotations if document is not None else app.env.temp_data.get("annotations", {})
    if name not in recorded:
        return
    constructor: Any = obj.__init__  # type: ignore[misc]
    try:
        hints = typing.get_type_hints(constructor)
    except Exception:  # a forward reference that does not resolve: keep what autodoc recorded
        return
    mode: Literal["smart", "fully-qualified"] = (
        "smart" if app.config.autodoc_typehints_format == "short" else "fully-qualified"
    )
    for parameter, annotation in hints.items():
        if parameter != "return":
            recorded[name][parameter] = stringify_annotation(annotation, mode)


class FolderLinks(SphinxPostTransform):
    """
    A Markdown link to a folder of the repository (``[sb3_course/compare/](../sb3_course/compare/)``, which GitHub
    shows as the folder) has nothing to point to on the site: it renders as its text, unlinked, where MyST would warn.
    Links to files (download links) and pages are left to MyST, and so is any other link that does not resolve.
    """

    default_priority = 5  # before MyST's reference resolver (9)

    def run(self, **kwargs: Any) -> None:
        folder = Path(self.env.doc2path(self.env.docname)).parent
        for node in list(self.document.findall(addnodes.pending_xref)):
            target = node.get("reftarget", "")
            if node.get("reftype") == "myst" and node.get("refdomain") != "doc" and (folder / target).is_dir():
                node.replace_self(nodes.inline("", "", *node.children))


def resolve_by_name(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    """
    A reference to an object of ours by another path than the one documented resolves to the documented object of
    that name, where there is one: docstrings name ``sb3_course.offline.datasets.load_dataset`` (documented as
    ``sb3_course.offline.load_dataset``) or, inside ``sb3_course.planning.plots``, ``GridLayout``. (autodoc records
    the defining module as the canonical name of a class, not of a function.)
    """
    if node.get("refdomain") != "py":
        return None
    target = node["reftarget"].removeprefix("~").rsplit(".", 1)[-1]
    domain = env.get_domain("py")
    found = [
        name
        for name, entry in domain.objects.items()
        # (a class documented by its public path is also there by its canonical one, aliased)
        if name.startswith("sb3_course.") and name.rsplit(".", 1)[-1] == target and not entry.aliased
    ]
    if len(found) != 1:
        return None
    return domain.resolve_xref(env, node["refdoc"], app.builder, node["reftype"], found[0], node, contnode)


def setup(app: Any) -> None:
    app.connect("missing-reference", resolve_by_name)
    app.connect("autodoc-process-signature", constructor_typehints, priority=600)
    app.connect("autodoc-process-docstring", inherit_parameters)
    app.add_post_transform(FolderLinks)
