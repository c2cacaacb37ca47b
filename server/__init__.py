"""SuctionBoard evaluation server: settings, SQL models, state machine, HTTP API and admin CLI.

The server never scores anything itself: it stores archives, enqueues the worker by task name
(``server.queue``) and serves what the worker wrote.
"""
