"""``torchrun --nproc_per_node N -m archcomplete.train vqgan|transformer ...``: the train
commands of the CLI, as a module torchrun can start on every process."""

from archcomplete.cli import train_app

if __name__ == "__main__":
    train_app()
