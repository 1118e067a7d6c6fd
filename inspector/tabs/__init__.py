"""The inspector's tabs, one module each: a tab builds its GUI block, binds its callbacks next to
the elements they serve, and refreshes its outputs from what a redraw built. The tab's view
(:class:`inspector.app.ClientView`) owns the view state and the redraws; tabs change the state
through it and never draw the 3D scene themselves."""
