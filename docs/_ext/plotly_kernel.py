"""Kernel start-up of the documentation build (``PYTHONSTARTUP``, set by gridkit_docs.py).

Plotly figures are rendered as ``text/html``: the figure's ``<div>`` and the script that draws
it, without plotly.js (the page loads ``_static/plotly.min.js`` once) and without MathJax. The
drawing waits for ``DOMContentLoaded``, since the page's scripts come after its body.
"""

import plotly.io as pio
from plotly.io.base_renderers import MimetypeRenderer


class _SiteRenderer(MimetypeRenderer):
    def to_mimebundle(self, fig_dict):
        html = pio.to_html(fig_dict, include_plotlyjs=False, include_mathjax=False,
                           full_html=False, default_width="100%", default_height=525,
                           validate=False, config={"responsive": True})
        opening = '<script type="text/javascript">'
        head, _, rest = html.partition(opening)
        body, _, tail = rest.partition("</script>")
        html = (f"{head}{opening}document.addEventListener('DOMContentLoaded', function () "
                f"{{{body}}});</script>{tail}")
        return {"text/html": html}


pio.renderers["gridkit_site"] = _SiteRenderer()
pio.renderers.default = "gridkit_site"
del _SiteRenderer, MimetypeRenderer, pio
