"""Kernel start-up of the documentation build (``PYTHONSTARTUP``, set by gridkit_docs.py).

Plotly figures are rendered as ``text/html``: the figure's ``<div>`` and the script that draws
it, without plotly.js (the page loads ``_static/plotly.min.js`` once) and without MathJax. The
drawing waits for ``DOMContentLoaded``, since the page's scripts come after its body.
"""

import plotly.io as pio
from plotly.io.base_renderers import MimetypeRenderer


class _SiteRenderer(MimetypeRenderer):
    def to_mimebundle(self, fig_dict):
        import re  # here: the start-up's own names are deleted from the kernel's namespace

        from plotly.io import to_html

        html = to_html(fig_dict, include_plotlyjs=False, include_mathjax=False,
                       full_html=False, default_width="100%", default_height=525,
                       validate=False, config={"responsive": True})

        def wait_for_the_page(match):
            body = match.group(2)
            if "Plotly." not in body:
                return match.group(0)
            return (f"{match.group(1)}document.addEventListener('DOMContentLoaded', "
                    f"function () {{{body}}});</script>")

        html = re.sub(r'(<script[^>]*>)(.*?)</script>', wait_for_the_page,
                      html, flags=re.S)
        return {"text/html": html}


pio.renderers["gridkit_site"] = _SiteRenderer()
pio.renderers.default = "gridkit_site"
del _SiteRenderer, MimetypeRenderer, pio  # the kernel's namespace stays the notebook's
