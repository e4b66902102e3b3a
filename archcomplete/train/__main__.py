"""``torchrun --nproc_per_node N -m archcomplete.train vqgan|transformer|upsampler ...``: the
train commands of the CLI (``archcomplete/cli/train.py``, and nothing else of it), as a module
torchrun can start on every process."""

from archcomplete.cli.train import train_app

if __name__ == "__main__":
    train_app()
