"""The real-time two-site loop (in progress): packets between the sites (:mod:`bilateral.realtime.messages`)."""
