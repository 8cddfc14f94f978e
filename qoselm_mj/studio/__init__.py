"""The scenario studio (`qoselm-mj studio`): a local web page to edit a scenario file with
the live shortest path, the checks of `scenario check` and a run's agent; an entry-point
layer on top of the others.  `document` (the page's state <-> the file's bytes), `agent`
(a saved agent's rollouts off the server's loop), `server` (Tornado, the `studio` extra),
`command` (the CLI)."""
