"""`rcp-gateway monitor`: a receive-only node that shows the bus (state.py: the pure state fed
by frames; feed.py: live bus or log, in a thread; text.py: the view in words; app.py: the
textual terminal app, optional extra `monitor`)."""
