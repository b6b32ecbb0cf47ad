"""Sphinx extension of gridkit's documentation site.

- **Plotly figures offline.** The notebooks' kernels start with ``plotly_kernel.py`` (through
  ``PYTHONSTARTUP``, which IPython kernels run), which makes plotly render every figure as a
  ``<div>`` plus the script that draws it, without plotly.js. plotly.js itself is copied once
  from the installed plotly package to ``_static/plotly.min.js`` and loaded only by the pages
  that draw a figure: no CDN, nothing fetched when a page is opened.
- **Short Python references.** Docstrings name objects as the code around them does
  (``:class:`FairParams```, ``:func:`gridkit.relax```, ``:meth:`NurbsSurface.from_data```). A
  reference Sphinx cannot find as written is resolved to the documented object it names: the
  module of a lazy ``gridkit.NAME``, else the one documented object whose full name ends with
  it (the page's own module first). A reference to an object that exists in the code but is not
  in the reference (private helpers, undocumented constants) is set as code; a reference to
  nothing that exists stays a warning, so ``-W`` fails the build.
- **Links to repository files.** The Markdown pages link to files beside docs/ (``../scripts/``,
  ``../case_studies/``) for readers on a code-hosting site. In the site such a link becomes the
  path in code style when the path exists in the repository; a link to a path that does not
  exist stays a broken reference (a warning, so ``-W`` fails the build). ``../notebooks/...``
  links go to the site's own notebook pages.
"""

from __future__ import annotations

import importlib
import os
import shutil
from pathlib import Path
from typing import Any

from docutils import nodes
from sphinx import addnodes
from sphinx.transforms.post_transforms import SphinxPostTransform

HERE = Path(__file__).resolve().parent
REPOSITORY = HERE.parents[1]
PLOTLY_JS = "plotly.min.js"


def _plotly_js() -> Path:
    import plotly

    return Path(plotly.__file__).resolve().parent / "package_data" / PLOTLY_JS


def _kernel_environment(app: Any, config: Any) -> None:
    # read by every kernel myst-nb starts (the build's own environment is inherited)
    os.environ["PYTHONSTARTUP"] = str(HERE / "plotly_kernel.py")
    os.environ.pop("PLOTLY_RENDERER", None)


def _page_scripts(app: Any, pagename: str, templatename: str, context: dict,
                  doctree: Any) -> None:
    if "Plotly.newPlot" in context.get("body", ""):
        app.add_js_file(PLOTLY_JS, priority=200)


def _copy_plotly(app: Any, exception: BaseException | None) -> None:
    if exception is None and app.builder.format == "html":
        static = Path(app.outdir) / "_static"
        static.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(_plotly_js(), static / PLOTLY_JS)


class _RepositoryLinks(SphinxPostTransform):
    """MyST links to paths outside docs/ (before MyST resolves them; priority below its 9)."""

    default_priority = 8

    def run(self, **kwargs: Any) -> None:
        env = self.env
        srcdir = Path(env.srcdir).resolve()
        for node in list(self.document.findall(addnodes.pending_xref)):
            if node.get("refdomain") != "myst" and node.get("reftype") != "myst":
                continue
            target = node.get("reftarget", "")
            if not target or "://" in target:
                continue
            docname = node.get("refdoc", env.docname)
            path = (Path(env.doc2path(docname)).parent / target.split("#")[0]).resolve()
            try:
                path.relative_to(srcdir)
                continue  # inside the site: MyST's business
            except ValueError:
                pass
            try:
                relative = path.relative_to(REPOSITORY)
            except ValueError:
                continue
            if not path.exists():
                continue  # a broken link: MyST warns
            text = node.astext() or str(relative)
            if relative.parts[:1] == ("notebooks",):
                page = "notebooks/" + relative.stem if path.is_file() else "examples"
                uri = self.app.builder.get_relative_uri(docname, page)
                ref = nodes.reference("", "", internal=True, refuri=uri)
                ref += nodes.literal(text, text)
                node.replace_self(ref)
            else:
                node.replace_self(nodes.literal(text, text))


def _python_object(name: str, context: str | None) -> bool:
    """Whether ``name`` is an object of the code, seen from module ``context`` or absolute."""
    bases = [""]
    if context:
        parts = context.split(".")
        bases = [".".join(parts[:k]) + "." for k in range(len(parts), 0, -1)] + [""]
    for base in bases:
        parts = (base + name).split(".")
        for cut in range(len(parts), 0, -1):
            try:
                value: Any = importlib.import_module(".".join(parts[:cut]))
            except ImportError:
                continue
            try:
                for attr in parts[cut:]:
                    value = getattr(value, attr)
            except AttributeError:
                break
            return True
    return False


def _python_reference(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    target = node.get("reftarget", "")
    module = node.get("py:module")
    py = env.get_domain("py")
    candidates = []
    head, _, rest = target.partition(".")
    if head == "gridkit" and rest:
        import gridkit

        lazy = getattr(gridkit, "_LAZY", {})
        first = rest.split(".")[0]
        if first in lazy:
            candidates.append(f"{lazy[first]}.{rest}")
    names = list(py.objects)
    if not candidates:
        ending = "." + target
        found = [n for n in names if n.endswith(ending)]
        if module and len(found) > 1:
            found = [n for n in found if n.startswith(module + ".")] or found
        if len(found) == 1:
            candidates = found
    for full in candidates:
        if full in py.objects:
            entry = py.objects[full]
            uri = app.builder.get_relative_uri(node["refdoc"], entry.docname)
            ref = nodes.reference("", "", internal=True, refuri=f"{uri}#{entry.node_id}",
                                  reftitle=full)
            ref += contnode
            return ref
    if _python_object(target, module):
        return nodes.literal(contnode.astext(), contnode.astext())
    return None


def _missing_reference(app: Any, env: Any, node: Any, contnode: Any) -> Any:
    if node.get("refdomain") == "py":
        return _python_reference(app, env, node, contnode)
    return None


def _module_headings(app: Any, what: str, name: str, obj: Any, options: Any,
                     lines: list[str]) -> None:
    """Headings of module docstrings (``Examples`` / ``--------``) as rubrics: one page holds
    several modules, and sections of the same name on it would be duplicate labels."""
    if what != "module":
        return
    for i in range(len(lines) - 1):
        title, rule = lines[i].strip(), lines[i + 1].strip()
        if title and rule and set(rule) <= set("-=~") and len(rule) == len(title):
            lines[i], lines[i + 1] = f".. rubric:: {title}", ""


def setup(app: Any) -> dict[str, Any]:
    app.connect("config-inited", _kernel_environment)
    app.connect("autodoc-process-docstring", _module_headings, priority=400)
    app.connect("html-page-context", _page_scripts)
    app.connect("build-finished", _copy_plotly)
    app.connect("missing-reference", _missing_reference)
    app.add_post_transform(_RepositoryLinks)
    return {"parallel_read_safe": False, "parallel_write_safe": True}
