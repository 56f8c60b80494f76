# The demo's model: the cpu recipe on the demo scene (synthetic:ceiling, layout 0). `reloc demo` ships it trained
# (reloc/assets/demo_ceiling.pt); `reloc demo --retrain` runs this recipe from scratch.
description: the demo's model, the cpu recipe on synthetic:ceiling layout 0 (shipped trained with the package)
hardware: 2 CPU cores
expected: as cpu; the shipped checkpoint's figures are in reloc/assets/demo_ceiling.json
base: cpu
