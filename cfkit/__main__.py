"""`python -m cfkit`: the `cfkit` command (for launchers that run a module, e.g. `torchrun -m cfkit train ...`)."""

from cfkit.cli import main

if __name__ == "__main__":
    main()
