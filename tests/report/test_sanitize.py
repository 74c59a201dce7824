"""Figures treated as data: each way of running code from a figure fragment is removed.

Each hostile fragment is sanitised and the result parsed again: no element or attribute
that can run code may be left, while what draws (paths, images, animations of shapes)
stays.
"""

from __future__ import annotations

import re
from html.parser import HTMLParser

import pytest

from rrbench.report.sanitize import sanitize_figure


class Tokens(HTMLParser):
    """Every element and attribute of a fragment, as a browser-like parser sees them."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[str] = []
        self.attrs: list[tuple[str, str, str]] = []
        self.comments = 0

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        self.attrs += [(tag, k, v or "") for k, v in attrs]

    handle_startendtag = handle_starttag

    def handle_comment(self, data):
        self.comments += 1


def tokens(fragment: str) -> Tokens:
    parser = Tokens()
    parser.feed(fragment)
    parser.close()
    return parser


def runs_code(fragment: str) -> list[str]:
    """What in ``fragment`` could run code or load a document, as a list of findings."""
    found = []
    parsed = tokens(fragment)
    for tag in parsed.tags:
        if tag in ("script", "foreignobject", "iframe", "object", "embed", "style", "base"):
            found.append(f"<{tag}>")
    for tag, name, value in parsed.attrs:
        url = re.sub(r"[\x00-\x20\x7f]", "", value).lower()
        if name.rpartition(":")[2].startswith("on"):
            found.append(f"{tag} {name}")
        if url.startswith(("javascript:", "vbscript:")) or "javascript:" in url:
            found.append(f"{tag} {name}={value!r}")
        if url.startswith("data:") and not url.startswith("data:image/"):
            found.append(f"{tag} {name} data URL")
        if tag == "use" and name.endswith("href") and not value.startswith("#"):
            found.append(f"use {name}={value!r}")
        if name == "style" and ("\\" in value or "expression(" in value.lower()):
            found.append(f"{tag} style {value!r}")
        if tag in ("set", "animate") and name == "attributename":
            if value.lower().endswith("href") or value.lower().startswith("on"):
                found.append(f"{tag} animating {value}")
    if parsed.comments:
        found.append("comment")
    return found


HOSTILE = {
    "script": '<img src="data:image/png;base64,AAAA"><script>alert(1)</script>',
    "script in svg": "<svg><g><script>alert(1)</script><path d='M0 0'/></g></svg>",
    "upper-case script": "<SCRIPT SRC=//evil.example/x.js></SCRIPT>",
    "event attribute": '<svg onload="alert(1)"><rect width="1" OnClick="x()"/></svg>',
    "namespaced event": '<svg><a xlink:onclick="alert(1)"><path d="M0 0"/></a></svg>',
    "foreign object": (
        "<svg><foreignObject><body><img src=x onerror=alert(1)></body></foreignObject></svg>"
    ),
    "javascript link": '<svg><a href="javascript:alert(1)"><text>x</text></a></svg>',
    "obfuscated scheme": '<a href=" jav&#x09;ascript&colon;alert(1)">x</a>',
    "xlink javascript": '<svg><a xlink:href="JaVaScRiPt:alert(1)"><path d="M0 0"/></a></svg>',
    "data html link": '<a href="data:text/html;base64,PHNjcmlwdD4=">x</a>',
    "data html img": '<img src="data:text/html,<script>alert(1)</script>">',
    "external use": '<svg><use href="https://evil.example/x.svg#a"/></svg>',
    "animated href": (
        '<svg><a><animate attributeName="href" values="javascript:alert(1)"/>'
        "<text>x</text></a></svg>"
    ),
    "set onmouseover": '<svg><set attributeName="onmouseover" to="alert(1)"/></svg>',
    "style with markup": "<svg><style><img src=x onerror=alert(1)></style></svg>",
    "style url": '<svg><rect style="fill:url(javascript:alert(1))"/></svg>',
    "style escape": '<svg><rect style="background:\\75rl(x)"/></svg>',
    "comment trick": "<!--><script>alert(1)</script>-->",
    "iframe srcdoc": '<iframe srcdoc="<script>alert(1)</script>"></iframe>',
    "meta refresh": '<meta http-equiv="refresh" content="0;url=javascript:alert(1)">',
    "unclosed script": "<svg><path d='M0 0'/><script>alert(1)",
}


@pytest.mark.parametrize("name", sorted(HOSTILE))
def test_a_hostile_fragment_keeps_nothing_that_runs(name):
    fragment = HOSTILE[name]
    assert runs_code(fragment), "the case must be hostile before it is sanitised"
    clean = sanitize_figure(fragment)
    assert runs_code(clean) == []
    assert sanitize_figure(clean) == clean  # and it is stable


def test_what_draws_stays_with_its_case():
    fragment = (
        '<figure class="rr-figure"><div class="rr-player" data-duration="2">'
        '<svg viewBox="0 0 10 10" width="10"><defs><linearGradient id="g"><stop offset="0"/>'
        '</linearGradient></defs><path id="p" d="M0 0 L1 1" style="stroke:#333;fill:url(#g)">'
        '<animate attributeName="d" dur="2s" values="M0 0;M1 1"/></path>'
        '<use href="#p"/><text x="1">a &lt; b</text></svg>'
        '<input type="range" min="0" max="2" step="any" value="0"></div>'
        '<img src="data:image/png;base64,iVBORw0KGgo=" alt="t"></figure>'
    )
    assert sanitize_figure(fragment) == fragment


def test_a_quote_in_a_value_cannot_end_the_attribute():
    clean = sanitize_figure('<img alt=\'a" onerror="alert(1)\' src="data:image/png;base64,A">')
    assert runs_code(clean) == []
    assert tokens(clean).attrs[0] == ("img", "alt", 'a" onerror="alert(1)')
