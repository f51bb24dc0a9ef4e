"""``magvla review``: curation in the browser.

state.py      the sessions under review: rows (the columns and flags of ``magvla episodes``, checked in the
              background), one episode at a time, the decisions (through ``curation.decide`` and
              ``labels.override.move_switch``, the code and lock the CLI uses), a version the page polls
timeline.py   what is drawn for one episode: the arms' paths on the image, the phases, the speed profile,
              stalls and dropped frames (``magvla report``'s strips draw the same numbers)
server.py     the aiohttp server on 127.0.0.1 with a random token in the URL, and its JSON API
static/       the page (plain HTML, CSS and JavaScript: no build step)
"""
