"""The console's widgets: they render view models and post past-tense messages; they never
touch the store or the network (the role screens do, through `ConsoleSession`)."""
