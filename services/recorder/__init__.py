"""Session recordings: MCAP files of the stack's messages (``mcapio``); the recorder service (issue 8) uses it."""
