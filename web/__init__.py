"""SuctionBoard web pages: Jinja2 templates and local static assets over the JSON API.

``web.routes`` exports ``router`` (HTML pages + the small JSON endpoints the pages need that the
API lacks, e.g. the 3-D view data) and ``STATIC_DIR`` (mounted at ``/static`` by the server app).
"""
