"""CAN bus hardware layer: T-Motor AK MIT-mode frames (`mit`), bus-load budgets
(`budget`), the TOML hardware description (`config`), a drive emulator (`emulator`) and
the bus master (`master`). Modules are imported on demand; importing this package opens
no bus and builds nothing."""
