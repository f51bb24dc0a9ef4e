"""The ``magvla`` command line: thin over ``magvla_data`` and ``magvla_model``."""

from __future__ import annotations

import typer

from cli import dataset, demo, evaluate, inspect, labels, record, rollout, sim, train

app = typer.Typer(
    name="magvla",
    help=(
        "magvla turns teleoperated sessions of a bimanual magnetic microrobot rig (two magnets on two Sensapex "
        "manipulators, two Geomagic Touch devices, a top-down microscope) into a trained Mag-VLA policy. "
        "No hardware? Everything runs on the built-in simulated rig."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
app.add_typer(sim.app, name="sim")
app.command("record")(record.record)
app.command("recover")(record.recover)
app.command("label-phases")(labels.label_phases)
app.command("build-dataset")(dataset.build)
app.command("inspect")(inspect.inspect)
app.command("train")(train.train)
app.command("evaluate")(evaluate.evaluate)
app.command("replay")(rollout.replay)
app.command("rollout")(rollout.rollout)
app.command("demo")(demo.demo)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
