"""Pieces of dichroma's HTML pages: PNG figures embedded as data URIs and tables, every string escaped."""

from __future__ import annotations

import base64
import html
import io

import numpy as np

from . import render


def png_base64(rgb=None, figure=None, upscale=1):
    """A PNG (of an image in [0, 1], or of a matplotlib figure) as base64 text for a data URI."""
    if figure is not None:
        buffer = io.BytesIO()
        figure.savefig(buffer, format="png")
        data = buffer.getvalue()
    else:
        data = render.png_bytes(rgb, upscale)
    return base64.b64encode(data).decode("ascii")


def figure_html(data, caption, css_class=""):
    """A figure of the page: the base64 PNG ``data`` with its caption (escaped)."""
    return (
        f'<figure><img class="{css_class}" src="data:image/png;base64,{data}" alt="{html.escape(caption)}">'
        f"<figcaption>{html.escape(caption)}</figcaption></figure>"
    )


def table_html(header, rows):
    """An HTML table; ``header`` None for one without a header row."""
    head = "" if header is None else "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
    body = []
    for row in rows:
        cells = []
        for value in row:
            if isinstance(value, tuple) and value and value[0] == "swatch":
                r, g, b = (int(round(255 * float(np.clip(c, 0, 1)))) for c in value[1])
                cells.append(f'<td><span class="swatch" style="background: rgb({r}, {g}, {b})"></span></td>')
            elif isinstance(value, (float, np.floating)):
                cells.append(f'<td class="num">{"—" if not np.isfinite(value) else f"{value:.4g}"}</td>')
            else:
                cells.append(
                    f'<td class="num">{html.escape(str(value))}</td>'
                    if isinstance(value, (int, np.integer))
                    else f"<td>{html.escape(str(value))}</td>"
                )
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table>{f'<tr>{head}</tr>' if head else ''}{''.join(body)}</table>"
