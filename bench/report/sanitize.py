"""Figures treated as data: the markup a figure may bring into the report, and nothing more.

A figure reaches the report as an HTML fragment (an ``<img>`` of a base64 PNG or SVG, an
inline SVG player) drawn by this process, by a drawing worker that imported the run's
plugins, or read back from the figure cache on disk, which any process of the user can
write. None of these is trusted: :func:`sanitize_figure` re-writes every fragment from
its parsed tokens before :func:`rrbench.report.html.page` puts it into the page, so that a
fragment can draw but not run anything:

- dropped with everything inside them: ``<script>``, ``<foreignObject>``, ``<style>``,
  frames, objects and embeds, forms, ``<template>``, ``<meta>``, ``<link>``, ``<base>``
  and the raw-text elements whose content a browser would not parse as this module does
  (``<noscript>``, ``<xmp>``, ``<textarea>``, ...), comments, declarations and
  processing instructions;
- dropped attributes: every event handler (``on*``), any value that is a
  ``javascript:``, ``vbscript:`` or ``data:`` URL (after removing whitespace and control
  characters, as browsers do; only ``data:image/`` in the ``src`` or ``href`` of an image),
  a ``<use>`` reference that is not a fragment of this page (``#id``), a ``style`` with
  a ``url()`` that is not a fragment, an ``expression()``, an import or a CSS escape;
- dropped animation elements (``<set>``, ``<animate>``, ...) that animate a link or an
  event handler, the way to smuggle a ``javascript:`` URL past the attribute rules;
- every text and attribute value re-escaped, so no token can end early.

An SVG's element and attribute names keep their case (``viewBox``, ``linearGradient``).
"""

from __future__ import annotations

import html
import re
from html.parser import HTMLParser

#: Elements dropped with their whole content (lower case, as the parser gives them).
DROPPED_ELEMENTS = frozenset(
    {
        "script",
        "foreignobject",
        "style",
        "iframe",
        "frame",
        "frameset",
        "object",
        "embed",
        "applet",
        "noscript",
        "noembed",
        "noframes",
        "xmp",
        "plaintext",
        "textarea",
        "template",
        "form",
        "select",
        "math",
        "portal",
        "base",
        "meta",
        "link",
        "handler",
        "listener",
    }
)
#: Elements that never have content (no end tag to wait for).
VOID_ELEMENTS = frozenset(
    {"area", "br", "col", "embed", "hr", "img", "input", "link", "meta", "param", "source", "wbr"}
    | {"base", "track"}
)
#: SVG animation elements: dropped when they animate a link or an event handler.
ANIMATIONS = frozenset({"set", "animate", "animatetransform", "animatemotion", "animatecolor"})
#: URL schemes that run or load code, refused in any attribute value.
_BAD_SCHEME = re.compile(r"^(javascript|vbscript|livescript|data):", re.IGNORECASE)
#: What browsers ignore inside a URL's scheme: whitespace and control characters.
_IGNORED_IN_URL = re.compile(r"[\x00-\x20\x7f]+")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.:-]*$")
_CSS_URL = re.compile(r"url\s*\(\s*(['\"]?)([^'\")]*)", re.IGNORECASE)
_CSS_BAD = re.compile(r"expression\s*\(|javascript:|@import|behavior\s*:|-moz-binding|\\", re.I)
#: An attribute of a raw start tag, its value skipped whole (a base64 image is one value).
_RAW_ATTRIBUTE = re.compile(r"""[\s/]+([^\s/>"'=]+)(?:\s*=\s*(?:"[^"]*"|'[^']*'|[^\s>]*))?""")


def _attribute_text(value: str) -> str:
    """``value`` for a double-quoted attribute: ``&``, ``<``, ``>`` and ``"`` escaped."""
    return html.escape(value, quote=False).replace('"', "&quot;")


def _is_image_data(value: str) -> bool:
    return bool(re.match(r"^data:image/(png|jpeg|gif|webp|svg\+xml)[;,]", value, re.IGNORECASE))


def _safe_attribute(tag: str, name: str, value: str | None) -> bool:
    """Whether attribute ``name`` (lower case) of element ``tag`` may stay."""
    if not _NAME.match(name) or name.rpartition(":")[2].startswith("on"):
        return False
    if name in ("srcdoc", "formaction", "action"):
        return False
    if value is None:
        return True
    # the scheme as a browser reads it: up to the first ":", without whitespace and controls
    url = _IGNORED_IN_URL.sub("", value.partition(":")[0]) + ":" if ":" in value else ""
    if _BAD_SCHEME.match(url):
        return (
            name in ("src", "href", "xlink:href")
            and tag in ("img", "image")
            and _is_image_data(_IGNORED_IN_URL.sub("", value[:64]))
        )
    if tag == "use" and name in ("href", "xlink:href") and not value.strip().startswith("#"):
        return False
    if name == "style":
        if _CSS_BAD.search(value):
            return False
        if any(not target.strip().startswith("#") for _, target in _CSS_URL.findall(value)):
            return False
    return True


class _Sanitiser(HTMLParser):
    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.out: list[str] = []
        self.dropping: list[str] = []  # the open elements of a dropped subtree
        self.case: dict[str, str] = {}  # element names as written (an SVG's camelCase)

    def _emit_start(self, tag: str, attrs: list[tuple[str, str | None]], closed: bool) -> None:
        raw = self.get_starttag_text() or ""
        match = re.match(r"<\s*([^\s/>]+)", raw)
        shown = match.group(1) if match and match.group(1).lower() == tag else tag
        if not _NAME.match(shown):
            return
        self.case[tag] = shown
        cased = {n.lower(): n for n in _RAW_ATTRIBUTE.findall(raw, len(shown) + 1)}
        parts = [shown]
        for name, value in attrs:
            if not _safe_attribute(tag, name, value):
                continue
            shown_name = cased.get(name, name)
            if value is None:
                parts.append(shown_name)
            else:
                parts.append(f'{shown_name}="{_attribute_text(value)}"')
        self.out.append("<" + " ".join(parts) + ("/>" if closed else ">"))

    def _starts_drop(self, tag: str, attrs: list[tuple[str, str | None]]) -> bool:
        if tag in DROPPED_ELEMENTS:
            return True
        if tag in ANIMATIONS:
            target = dict(attrs).get("attributename") or ""
            target = target.strip().lower()
            return target in ("href", "xlink:href") or target.rpartition(":")[2].startswith("on")
        return False

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if self.dropping:
            if tag not in VOID_ELEMENTS:
                self.dropping.append(tag)
            return
        if self._starts_drop(tag, attrs):
            if tag not in VOID_ELEMENTS:
                self.dropping.append(tag)
            return
        self._emit_start(tag, attrs, closed=False)

    def handle_startendtag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        if self.dropping or self._starts_drop(tag, attrs):
            return
        self._emit_start(tag, attrs, closed=True)

    def handle_endtag(self, tag: str) -> None:
        if self.dropping:
            if tag in self.dropping:  # close up to the matching element
                while self.dropping and self.dropping.pop() != tag:
                    pass
            return
        if tag in DROPPED_ELEMENTS or not _NAME.match(tag):
            return
        self.out.append(f"</{self.case.get(tag, tag)}>")

    def handle_data(self, data: str) -> None:
        if not self.dropping:
            self.out.append(html.escape(data, quote=False))

    # comments, <!...> declarations, <?...?> instructions: never kept
    def handle_comment(self, data: str) -> None:
        return None

    def handle_decl(self, decl: str) -> None:
        return None

    def handle_pi(self, data: str) -> None:
        return None

    def unknown_decl(self, data: str) -> None:
        return None


def sanitize_figure(fragment: str) -> str:
    """``fragment`` (a figure's HTML or inline SVG) re-written from its tokens, without
    scripts, event handlers, foreign objects, style sheets or code-running URLs (see the
    module docstring); a clean figure keeps every element and attribute it draws with."""
    parser = _Sanitiser()
    parser.feed(str(fragment))
    parser.close()
    return "".join(parser.out)
