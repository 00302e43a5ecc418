"""The live web view: a page served by the daemon (the ``web`` frame sink, plugins/web.py).

:mod:`trackd.web.options` (its validated settings), :mod:`trackd.web.token` (the control token
file), :mod:`trackd.web.guard` (who may do what), :mod:`trackd.web.feed` (what the tick publishes
and how it reaches each client), :mod:`trackd.web.server` (the aiohttp application) and
``static/`` (the page). See docs/webview.md.
"""
