"""``geoloc fit-steerer``: fit a frozen backbone's quarter-turn steerer on a LEVIR-GM train split."""

from __future__ import annotations

import typer

from geoloc.cli.common import LevirGMDataOpt, OutOpt, err_console, handle_errors, print_json


@handle_errors
def fit_steerer_command(
    data: LevirGMDataOpt = ...,
    out: OutOpt = ...,
    backbone: str = typer.Option("xfeat", "--backbone", help="Frozen CNN backbone: xfeat, aliked-n16, …"),
    pairs: int = typer.Option(150, "--pairs", min=1, help="Train pairs to fit on (both images of each)."),
    held_out: int = typer.Option(20, "--held-out", min=1, help="Train pairs after those, scored only."),
):
    """Fit the matrices that predict the backbone's descriptors of an image turned by 1, 2 or 3 quarter turns from
    the unturned image's, into OUT/BACKBONE-steerer.pt (LoRetta's search ranks the turns with them:
    geoloc/data/xfeat-steerer.pt is this command's output for XFeat). Prints the held-out cosines as JSON."""
    from geoloc.training.steerer import fit_split_steerer, save_steerer

    err_console.print(f"fit-steerer: {backbone} on {pairs} pairs of {data}/train, {held_out} held out", highlight=False)
    steerer, report = fit_split_steerer(data, backbone, pairs, held_out)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"{backbone}-steerer.pt"
    save_steerer(steerer, path, report)
    print_json({"out": str(path), **report})


def register(app: typer.Typer) -> None:
    app.command("fit-steerer")(fit_steerer_command)
