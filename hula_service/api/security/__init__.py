"""Who may call and how much: API keys and their roles, the key middleware, the browser-origin
check of step streams, and the limits on what one key may take."""
