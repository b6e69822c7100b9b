"""Fault injection shared by both processes: the schedule format (:mod:`.schedule`), the
pure injector core (:mod:`.injector`), its wake-up timer (:mod:`.timer`) and the bus
wrapper (:mod:`.bus`). See docs/design.md §5."""
