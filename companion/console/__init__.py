"""The operator console in the browser (``companion console``): the swarm live over Zenoh, or
a flight replayed from its logs, drawn in one page served by aiohttp; operator commands through
:func:`companion.ground.operator_link.send_command`, like ``companion swarm``.

:mod:`~companion.console.feed` computes frames (pure), :mod:`~companion.console.live` watches
the swarm and sends commands, :mod:`~companion.console.replay` turns flight logs into frames,
:mod:`~companion.console.server` serves the page, its WebSocket and the command endpoint;
``static/`` holds the page itself (HTML, vanilla JS on canvas, CSS: nothing from the internet).
"""
