"""The Foresight simulator bridge: robosuite's NutAssemblySquare behind a line protocol."""
