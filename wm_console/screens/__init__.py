"""The console's dialogs and detail screens (help, prompts, snapshot viewer, object editor,
conflict view). They collect input and hand it to the role screen's callbacks."""
