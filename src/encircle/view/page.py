"""One self-contained HTML page from Bokeh models: scripts, styles and data inline.

Every page of :mod:`encircle.view` is written by :func:`standalone_html`:
Bokeh's own file template with its JavaScript and CSS embedded (``INLINE``
resources, no CDN), the data inside the document as base64 arrays, and a
Content-Security-Policy that forbids the page any request at all (``connect-src
'none'``, scripts and styles inline only, images from ``data:`` and ``blob:``).
The page therefore works offline, from a file or from the local server of
:mod:`encircle.view.serve`, and a browser refuses, with a console error, any
attempt to reach another host.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from importlib import resources
from pathlib import Path
from typing import Any

from ..files import atomic_write

__all__ = ["CONTENT_SECURITY_POLICY", "Behaviour", "page_document", "standalone_html", "write_page"]

#: What the page may load: nothing from any host; its inline scripts (Bokeh
#: compiles CustomJS callbacks with ``new Function``, hence 'unsafe-eval'),
#: inline styles, and images made in the page.
CONTENT_SECURITY_POLICY = (
    "default-src 'none'; script-src 'unsafe-inline' 'unsafe-eval'; "
    "style-src 'unsafe-inline'; img-src data: blob:; font-src data:; "
    "connect-src 'none'; base-uri 'none'; form-action 'none'"
)

_PREAMBLE = (
    "{% block preamble %}"
    f'<meta http-equiv="Content-Security-Policy" content="{CONTENT_SECURITY_POLICY}">'
    '<meta name="viewport" content="width=device-width, initial-scale=1">'
    "{% endblock %}"
)


class Behaviour:
    """The callbacks of a page: one script of this package, told by ``action`` what happened.

    Parameters
    ----------
    script : str
        File name of the JavaScript beside this module (``run_page.js``).
    models : iterable of bokeh.model.Model
        Models the script knows by their Bokeh ``name``, the name the page finds them
        by too (``get_model_by_name``): one name for each.
    **args
        The other CustomJS arguments every callback sees: lists and mappings of
        models, and data.

    Raises
    ------
    ValueError
        A model without a name, or a name given twice.
    """

    def __init__(self, script: str, models: Iterable[Any] = (), **args: Any) -> None:
        self.code = resources.files(__package__).joinpath(script).read_text(encoding="utf-8")
        self.args = dict(args)
        for model in models:
            if model.name is None or model.name in self.args:
                raise ValueError(f"{script}: got a model named {model.name!r}, expected a new name")
            self.args[model.name] = model

    def __call__(self, action: str, **extra: Any) -> Any:
        """A ``bokeh.models.CustomJS`` running the script with ``action`` and ``extra``."""
        from bokeh.models import CustomJS

        return CustomJS(args={**self.args, "action": action, **extra}, code=self.code)


def page_document(root: Any, title: str, on_ready: Callable[[], Any]) -> Any:
    """A Bokeh document holding ``root`` that runs ``on_ready()`` (a CustomJS) once loaded."""
    from bokeh.document import Document
    from bokeh.events import DocumentReady

    doc = Document(title=title)
    doc.add_root(root)
    doc.js_on_event(DocumentReady, on_ready())
    return doc


def standalone_html(root: Any, title: str) -> str:
    """The HTML text of one page holding the Bokeh model ``root`` and everything it needs.

    Parameters
    ----------
    root : bokeh.model.Model
        The page's layout.
    title : str
        The page's title (escaped by Bokeh's template).

    Returns
    -------
    str
        A complete HTML document: Bokeh's JavaScript and CSS inline, the
        document as JSON with its arrays in base64, the policy of
        :data:`CONTENT_SECURITY_POLICY`.
    """
    from bokeh.embed import file_html
    from bokeh.resources import INLINE

    return file_html(root, resources=INLINE, title=title, template=_PREAMBLE)


def write_page(html: str, path: str | Path) -> Path:
    """Write ``html`` to ``path`` whole or not at all (a temporary file, then a rename).

    Raises
    ------
    OSError
        The folder does not exist or cannot be written (the error names the file).
    """
    return atomic_write(path, html.encode("utf-8"))
