"""The control-room pages: static HTML, CSS and JavaScript (package data under ``static/``) over
the public ``/v1`` API, the session and the event stream."""
