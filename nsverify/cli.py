"""The ``nsverify`` command line.

``main(argv)`` returns the exit status:

* 0 -- success (for checks: everything verified);
* 1 -- a check ran and found a problem (a certificate or plan rejected, a network not
  certified, a bound not certified);
* 2 -- unusable input: a bad file, option or output path (refused before any work),
  or an input too large for the memory available; the message says what, where and
  how to fix it (:class:`~nsverify.errors.NsverifyError` and its ``diagnostics()``);
* 3 -- an internal error, i.e. a bug in nsverify: one short paragraph naming the
  exception, no traceback;
* 130 -- interrupted (Ctrl-C): one line saying what was saved.

Nothing is ever printed as a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from nsverify import __version__
from nsverify.errors import NsverifyError

__all__ = ["build_parser", "entry_point", "main"]


DOCS = ("Formats and guarantees: docs/spec.md (task specs), docs/formats.md (files), "
        "docs/guarantees.md (what each number means) in the nsverify repository.")


class _Help(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Show every option's default (none for flags and unset options); keep descriptions
    as written."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, [], argparse.SUPPRESS) or "default" in text:
            return text
        return super()._get_help_string(action) or text


Sub = argparse._SubParsersAction  # type: ignore[type-arg]


def _command(sub: Sub, name: str, summary: str, description: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=summary, description=description, epilog=DOCS,  # type: ignore[no-any-return]
                          formatter_class=_Help)


def _workers(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes for the per-network work (Ctrl-C stops them at once)")


def _scheduler(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="run the per-network (or per-chunk) work on Dask: tcp://HOST:8786 "
                        "(a running `dask scheduler`) or local:N (N local worker "
                        "processes); results are identical to a local run")


def _force(p: argparse.ArgumentParser, what: str = "an existing output file") -> None:
    p.add_argument("--force", action="store_true",
                   help=f"replace {what}; without it an existing output is refused (exit 2) "
                        "before any work starts.  Inputs are never replaced")


def _no_cache(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-cache", action="store_true",
                   help="re-run the exact certificate check even if this certificate and "
                        "library passed it before on this machine (the trust cache, "
                        "docs/formats.md)")


def _add_dfa(sub: Sub) -> None:
    p = _command(sub, "dfa", "compile a co-safe formula to its minimal good-prefix DFA",
                 "Compile FORMULA and print its DFA (a table by default).")
    p.add_argument("formula", metavar="FORMULA", help="a co-safe formula (docs/spec.md)")
    fmt = p.add_mutually_exclusive_group()
    fmt.add_argument("--json", action="store_true", help="print the DFA JSON (docs/formats.md)")
    fmt.add_argument("--dot", action="store_true", help="print Graphviz DOT")
    alpha = p.add_mutually_exclusive_group()
    alpha.add_argument("--props", metavar="a,b,...",
                       help="propositions (mask bit order) of the full-powerset alphabet; "
                            "default: the formula's, sorted")
    alpha.add_argument("--letters", metavar="'{} {a} {a,b}'",
                       help="an explicit alphabet: letters in braces, separated by spaces")
    p.add_argument("-o", "--output", metavar="FILE",
                   help="write to FILE (atomically; refused if it exists, unless --force)")
    _force(p)
    p.set_defaults(run=_run_dfa)


def _add_demo(sub: Sub) -> None:
    p = _command(sub, "demo", "the whole pipeline on a shipped scenario, with a report",
                 "Certify the shipped pre-trained library (or, with --train, train it by "
                 "Alg. 4), check its certificate exactly, plan with a fresh "
                 "key, verify the plan, report the bound, simulate and plot, on the Dubins "
                 "scenario (or the toy example with --quick), then prove a non-vacuous "
                 "interval on the 2-D robot (robust plan over constant networks, "
                 "simulated beside it); DIR/report.md puts V̂_0, the formal bounds and "
                 "the simulated rates side by side.")
    p.add_argument("--specs", metavar="DIR",
                   help="the specs folder; default: the shipped one")
    p.add_argument("--out", metavar="DIR", default="nsverify-demo",
                   help="a new folder for the demo's library, certificate, key, plan, "
                        "figures and report (built beside it and renamed into place; "
                        "refused if it exists, unless --force)")
    _force(p, "an existing DIR as a whole, with everything in it (swapped in when the "
              "new one is complete)")
    p.add_argument("--quick", action="store_true",
                   help="the paper's toy example instead of the Dubins scenario (seconds)")
    p.add_argument("--train", action="store_true",
                   help="Dubins: train the library (about 4 minutes on 2 cores) instead of "
                        "certifying the shipped pre-trained networks")
    p.set_defaults(run=_run_demo)


def _add_spec(sub: Sub) -> None:
    p = _command(sub, "spec", "task spec tools", "Task spec tools.")
    spec_sub = p.add_subparsers(dest="spec_command", metavar="ACTION", required=True)
    check = _command(spec_sub, "check", "validate a spec and summarise it",
                     "Validate FILE and print its grids, dynamics, propositions (polarity "
                     "and the cells each labels) and initial cells, after any warnings.")
    check.add_argument("file", metavar="FILE", help="the task spec (TOML, docs/spec.md)")
    check.set_defaults(run=lambda a: _lazy("spec", "run_spec_check")(a.file))


def _truncation(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text}") from None
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"must lie in [0, 1), got {text}")
    return value


def _add_abstract(sub: Sub) -> None:
    p = _command(sub, "abstract", "build the symbolic model (finite MDP) of a spec",
                 "Build the Gaussian-kernel MDP Σ̂ of FILE (layout: docs/formats.md).  "
                 "The model records the spec's, the grids' and its own sha256, and this "
                 "machine's trust cache records that it was built here: plan --model and "
                 "bound --model accept it for that spec only, and rebuild a model this "
                 "machine did not build.")
    p.add_argument("file", metavar="FILE", help="the task spec")
    p.add_argument("-o", "--output", metavar="MODEL.npz",
                   help="write the model (atomically; refused if it exists, unless --force)")
    _force(p)
    p.add_argument("--truncation", type=_truncation, default=1e-6,
                   help="drop entries below this mass, counting them as lost")
    _workers(p)
    _scheduler(p)
    _alg6(p)
    p.set_defaults(run=lambda a: _lazy("spec", "run_abstract")(a.file, a.output, a.truncation,
                                                               a.scheduler, a.workers,
                                                               imitation=a.imitation,
                                                               nearest=a.nearest,
                                                               force=a.force))


def _add_check_library(sub: Sub) -> None:
    p = _command(sub, "check-library", "certify every network of a library",
                 "Enumerate the linear regions of every network on its cell, check each "
                 "affine piece against its partition exactly, optionally project, and "
                 "write a certificate; then the trusted checker re-verifies it, and an "
                 "entry it rejects is reported \"unconfirmed\" (exit 1) and written as "
                 "status \"error\", never as certified.  The input library is never "
                 "modified.")
    p.add_argument("library", metavar="LIB", help="the library folder")
    p.add_argument("--spec", required=True, metavar="SPEC",
                   help="a spec on the library's grids (its grids are checked)")
    p.add_argument("--project", action="store_true",
                   help="repair violating networks by the projection LP (needs -o)")
    p.add_argument("-o", "--output", metavar="FIXED_LIB",
                   help="folder for the repaired library, written as a whole when the run "
                        "ends (refused if it exists, unless --force); with the certificate "
                        "in it (the default) the checkpoint is FIXED_LIB.checkpoint beside it")
    p.add_argument("--certificate", metavar="CERT",
                   help="certificate path; default: certificate.json in the output (or "
                        "input) library folder; refused if it exists, unless --force; "
                        "checkpoint: CERT.partial (a re-run resumes from it)")
    _force(p, "an existing FIXED_LIB (as a whole) or CERT")
    _workers(p)
    _scheduler(p)
    p.set_defaults(run=lambda a: _lazy("library", "run_check_library")(
        a.library, a.spec, a.project, a.output, a.certificate, a.workers, a.scheduler,
        a.force))


def _add_check_certificate(sub: Sub) -> None:
    p = _command(sub, "check-certificate", "re-verify a certificate exactly (exit 0 / 1 / 2)",
                 "Re-verify every claim of CERT in exact arithmetic, independently of the "
                 "code that produced it.  Always checks (never reads the verification "
                 "cache; a passing check is stored in it).")
    p.add_argument("certificate", metavar="CERT", help="the certificate JSON")
    p.add_argument("--library", required=True, metavar="LIB", help="the library it certifies")
    p.add_argument("--spec", metavar="SPEC",
                   help="also check that the spec uses the library's grids and that its "
                        "labelling is sound (a certificate binds the grids, not a task)")
    _workers(p)
    p.add_argument("--z3", action="store_true",
                   help="also prove coverage with z3 where a split-tree proof is given")
    _scheduler(p)
    p.set_defaults(run=lambda a: _lazy("checker", "run_check_certificate")(
        a.certificate, a.library, a.spec, a.workers, a.z3, a.scheduler))


def _epsilon(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text}") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text}")
    return value


def _add_bound(sub: Sub) -> None:
    p = _command(sub, "bound", "proved bounds and Theorem 1/2 margins for a certified library",
                 "Compute the proved interval (IMDP of the certified closed loop, confirmed "
                 "by the trusted checker) per initial cell, and the constants of Theorems 1 "
                 "and 2 from the spec, the verified certificate and the dynamics, for the "
                 "DP's policy, a signed plan's (--plan), or the robust policy over every "
                 "pair (--all-pairs; without --library: the bound of that policy with any "
                 "networks later certified into the pairs it runs; its lower end also "
                 "bounds the robust plan over such a library) (docs/guarantees.md).")
    p.add_argument("spec", metavar="SPEC", help="the task spec")
    p.add_argument("--library", metavar="LIB",
                   help="the certified library (required unless --all-pairs)")
    p.add_argument("--certificate", metavar="CERT",
                   help="its certificate (required with --library)")
    p.add_argument("--plan", metavar="PLAN", help="read V̂_0 from this signed plan instead of "
                                                   "running the DP")
    p.add_argument("--public-key", metavar="PUB", help="the key that verifies --plan")
    p.add_argument("--all-pairs", action="store_true",
                   help="the robust policy over every (q, P) pair, a pair without a "
                        "network being any network certified into P")
    p.add_argument("--pairs-out", metavar="PAIRS.json",
                   help="with --all-pairs: write the [q, P] pairs the robust policy runs "
                        "(a JSON list, for train --pairs or random-library --pairs)")
    p.add_argument("--model", metavar="MODEL.npz",
                   help="Σ̂ written by nsverify abstract for this spec on this machine "
                        "(skips building it; a model built elsewhere is rebuilt)")
    p.add_argument("--target-epsilon", type=_epsilon, metavar="E",
                   help="also report the grid refinement that brings the bound below E")
    p.add_argument("--json", action="store_true", help="print one JSON object (docs/guarantees.md)")
    p.add_argument("--no-interval", action="store_true",
                   help="only the Theorem 1/2 constants and bounds: skip the proved interval "
                        "(the IMDP and its check; the longest part on large grids)")
    _force(p, "an existing --pairs-out file")
    _workers(p)
    _scheduler(p)
    _no_cache(p)
    p.set_defaults(run=lambda a: _lazy("bound", "run_bound")(
        a.spec, a.library, a.certificate, a.plan, a.target_epsilon, a.json, a.workers,
        a.public_key, a.model, a.no_cache, a.all_pairs, a.pairs_out, a.force, a.scheduler,
        not a.no_interval))


def _add_keygen(sub: Sub) -> None:
    p = _command(sub, "keygen", "create an Ed25519 key pair for signing plans",
                 "Write a private key KEY (mode 0600) and its public key KEY.pub; existing "
                 "files are never replaced without --force.")
    p.add_argument("-o", "--output", required=True, metavar="KEY",
                   help="the private key file; the public key goes to KEY.pub")
    p.add_argument("--force", action="store_true",
                   help="replace an existing KEY and KEY.pub (the old key is lost)")
    p.set_defaults(run=lambda a: _lazy("plan", "run_keygen")(a.output, a.force))


def _add_plan(sub: Sub) -> None:
    p = _command(sub, "plan", "DP over the product MDP; write a signed plan",
                 "Check the certificate (or reuse a cached check), build the MDP over the "
                 "verified (q, P) pairs, run the DP of Alg. 3 and sign the plan.")
    p.add_argument("spec", metavar="SPEC", help="the task spec")
    p.add_argument("--library", required=True, metavar="LIB", help="the certified library")
    p.add_argument("--certificate", required=True, metavar="CERT", help="its certificate")
    p.add_argument("--key", required=True, metavar="KEY", help="the private key (keygen)")
    p.add_argument("-o", "--output", required=True, metavar="PLAN",
                   help="the signed plan (refused if it exists, unless --force)")
    _force(p)
    p.add_argument("--model", metavar="MODEL.npz",
                   help="Σ̂ written by nsverify abstract for this spec on this machine "
                        "(skips building it; a model built elsewhere is rebuilt)")
    p.add_argument("--all-pairs", action="store_true",
                   help="plan over every (q, P) pair (Runtime-Select with centre "
                        "controllers), not only the library's; run it with simulate "
                        "--transfer, which trains the missing networks (Alg. 5)")
    p.add_argument("--robust", action="store_true",
                   help="plan on the interval abstraction (IMDP) instead of the point DP: "
                        "at every step, cell and DFA state the verified network (with "
                        "--all-pairs: or any network certified into P) that maximises the "
                        "proved lower bound; the plan carries its proved lower and upper "
                        "values, signed only once the trusted checker confirmed them")
    _workers(p)
    _scheduler(p)
    _no_cache(p)
    p.set_defaults(run=lambda a: _lazy("plan", "run_plan")(
        a.spec, a.library, a.certificate, a.key, a.output, a.workers, a.model, a.no_cache,
        a.all_pairs, a.force, a.robust, a.scheduler))


def _add_verify_plan(sub: Sub) -> None:
    p = _command(sub, "verify-plan", "verify a signed plan (exit 0 / 1 / 2)",
                 "Check the signature first, then the payload, every array hash and, when "
                 "given, the spec, library and certificate hashes; with the spec, the "
                 "trusted checker re-derives that every cell label is sound.")
    p.add_argument("plan", metavar="PLAN", help="the signed plan")
    p.add_argument("--public-key", required=True, metavar="PUB", help="the signer's KEY.pub")
    p.add_argument("--spec", metavar="SPEC", help="check the plan was made for this spec")
    p.add_argument("--library", metavar="LIB", help="check the plan was made for this library")
    p.add_argument("--certificate", metavar="CERT",
                   help="check the plan was made with this certificate")
    p.add_argument("--recheck", action="store_true",
                   help="re-run the exact check (never cached) and the DP, and compare the "
                        "policy and values bit for bit (needs --spec, --library, "
                        "--certificate)")
    _workers(p)
    p.set_defaults(run=lambda a: _lazy("plan", "run_verify_plan")(
        a.plan, a.public_key, a.spec, a.library, a.certificate, a.recheck, a.workers))


def _add_simulate(sub: Sub) -> None:
    p = _command(sub, "simulate", "Monte-Carlo closed-loop runs of a verified plan",
                 "Run the composed planner on the true stochastic kernel from uniform points "
                 "of the initial cells; print the empirical satisfaction with its "
                 "Clopper-Pearson interval beside V̂_0, the Theorem 1 bound and (with "
                 "--certificate) the proved interval.")
    p.add_argument("plan", metavar="PLAN", help="the signed plan")
    p.add_argument("--library", required=True, metavar="LIB", help="the plan's library")
    p.add_argument("--spec", required=True, metavar="SPEC", help="the plan's spec")
    p.add_argument("--public-key", required=True, metavar="PUB", help="the signer's KEY.pub")
    p.add_argument("--episodes", type=int, default=1000, metavar="N", help="closed-loop runs")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed of the runs")
    p.add_argument("--plot", metavar="OUT.png", help="plot the workspace with 60 runs "
                                                      "(outputs: refused if they exist, "
                                                      "unless --force)")
    p.add_argument("--value-plot", metavar="OUT.png",
                   help="plot V̂_0 per cell (one panel per heading slice in 3-D)")
    p.add_argument("--transfer", action="store_true",
                   help="train, certify and verify networks the plan selects but the "
                        "library lacks (Alg. 5; plan with --all-pairs)")
    p.add_argument("--transfer-out", metavar="NEW_LIB",
                   help="folder of the new library version; default: LIB-transfer "
                        "(written as a whole at the end)")
    p.add_argument("--transfer-episodes", type=int, default=80, metavar="N",
                   help="PPO episodes per transferred network")
    p.add_argument("--certificate", metavar="CERT",
                   help="the plan's certificate (LIB's): print the proved interval of the "
                        "plan's policy, derived by the trusted checker, beside the "
                        "simulated rate (a rate outside it beyond its 99%% interval is a "
                        "DEFECT: exit 1); with --transfer also the entries the new version "
                        "reuses")
    p.add_argument("--summary", metavar="OUT.json",
                   help="also write the figures (rate, interval, V̂_0, bound) as JSON")
    _force(p, "existing --plot, --value-plot, --summary files and --transfer-out folder")
    p.set_defaults(run=lambda a: _lazy("simulate", "run_simulate")(
        a.plan, a.library, a.spec, a.public_key, a.episodes, a.seed, a.plot, a.value_plot,
        a.transfer, a.transfer_out, a.transfer_episodes, a.certificate, a.summary, a.force))


def _add_import_export(sub: Sub) -> None:
    p = _command(sub, "import-library", "build a library from networks trained elsewhere",
                 "Build LIB from one ONNX file per (q, P) pair (--list: JSON "
                 '[{"q", "P", "onnx"}] or CSV q,P,onnx) or from a torch bundle (--torch: '
                 '{"entries": [[q, P]], "state_dicts": [...]} of Sequential(Linear, ReLU, '
                 "..., Linear)).  Certify it next with check-library --project.")
    p.add_argument("spec", metavar="SPEC", help="the spec whose grids the library uses")
    p.add_argument("--list", metavar="NETS", help="a JSON or CSV list of q, P, onnx path")
    p.add_argument("--torch", metavar="BUNDLE.pt", help="a torch.save bundle of state dicts")
    p.add_argument("-o", "--output", required=True, metavar="LIB",
                   help="the library folder (refused if it exists, unless --force)")
    _force(p, "an existing LIB as a whole, with everything in it")
    p.set_defaults(run=lambda a: _lazy("onnx", "run_import_library")(
        a.spec, a.list, a.torch, a.output, a.force))
    p = _command(sub, "export-onnx", "write one network of a library as ONNX",
                 "Write NN_(q,P) of LIB as an ONNX model (VNN-COMP conventions, float64).")
    p.add_argument("library", metavar="LIB", help="the library folder")
    p.add_argument("--entry", required=True, metavar="q,P", help="the pair to export")
    p.add_argument("-o", "--output", required=True, metavar="NET.onnx",
                   help="the ONNX file (refused if it exists, unless --force)")
    _force(p)
    p.set_defaults(run=lambda a: _lazy("onnx", "run_export_onnx")(a.library, a.entry,
                                                                   a.output, a.force))


def _add_random_library(sub: Sub) -> None:
    p = _command(sub, "random-library", "write a random (or constant) library for a spec",
                 "Random local networks for SPEC, for tests and benchmarks; most need the "
                 "projection (check-library --project).  With --constant, constant "
                 "networks at the partition centres (hidden weights 0, output weights 0, "
                 "output bias the centre b' of P), which thin partitions (K' ranges around "
                 "0) certify as they stand.")
    p.add_argument("spec", metavar="SPEC", help="the task spec (its grids)")
    p.add_argument("-o", "--output", required=True, metavar="LIB",
                   help="the library folder (refused if it exists, unless --force)")
    _force(p, "an existing LIB as a whole, with everything in it")
    p.add_argument("--hidden", default="6", help="hidden layer sizes, e.g. 6 or 16,16")
    p.add_argument("--constant", action="store_true",
                   help="constant networks u = b' at the partition centres (one linear "
                        "region per cell), not random ones")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--entries", type=int, default=None, metavar="K",
                       help="only K random (q, P) pairs; default: all")
    which.add_argument("--pairs", metavar="all|used|FILE",
                       help="these pairs: all, used (Alg. 4, as train --pairs used) or a "
                            "JSON list of [q, P] (e.g. bound --all-pairs --pairs-out)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.set_defaults(run=lambda a: _lazy("library", "run_random_library")(
        a.spec, a.output, a.hidden, a.entries, a.seed, a.force, a.constant, a.pairs))


def _add_train(sub: Sub) -> None:
    p = _command(sub, "train", "formally train and certify a library (Alg. 1, 2, 4)",
                 "Train one local network per (q, P) pair by batched PPO on the spec's "
                 "[training] settings, project every output layer into its partition "
                 "(Alg. 1), certify every network exactly, and write LIB with "
                 "LIB/certificate.json.")
    p.add_argument("spec", metavar="SPEC", help="the spec: grids, dynamics, [training]")
    p.add_argument("-o", "--output", required=True, metavar="LIB",
                   help="the library folder to write (refused if it exists, unless --force)")
    p.add_argument("--tasks", nargs="+", default=[], metavar="TASK.toml",
                   help="more training tasks on the same grids (Alg. 4); SPEC is one too")
    p.add_argument("--pairs", metavar="all|used|FILE",
                   help="which (q, P) to train: all, used (the pairs the tasks' plans use, "
                        "Alg. 4) or a JSON list of [q, P] (default: used with --tasks or "
                        "--imitation, else all)")
    p.add_argument("--episodes", type=int, metavar="N",
                   help="PPO episodes per network; default: the spec's [training].episodes")
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="processes training chunks of networks in parallel")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cpu",
                   help="torch device (runs are bit-for-bit reproducible on cpu)")
    p.add_argument("--resume", action="store_true",
                   help="continue an interrupted run from LIB.checkpoint")
    p.add_argument("--projection", choices=("lp", "qp"), default="lp",
                   help="projection backend: lp (Prop. 2, HiGHS) or qp (Euclidean, "
                        "cvxpy + Clarabel); either way the result is checked exactly")
    _force(p, "an existing LIB as a whole, with everything in it (and discard "
              "LIB.checkpoint unless --resume)")
    _scheduler(p)
    _alg6(p)
    p.set_defaults(run=lambda a: _lazy("train", "run_train")(
        a.spec, a.output, a.tasks, a.pairs, a.episodes, a.workers, a.device, a.resume,
        a.projection, a.force, a.scheduler, imitation=a.imitation, nearest=a.nearest))


def _alg6(p: argparse.ArgumentParser) -> None:
    p.add_argument("--imitation", metavar="NET.onnx",
                   help="Alg. 6: an imitation network (nsverify imitate); only the --nearest "
                        "partitions per cell nearest to its action at the cell centre are used")
    p.add_argument("--nearest", type=int, metavar="I",
                   help="Alg. 6: partitions kept per cell (1 <= I <= M; I = M: every row)")


def _add_expert(sub: Sub) -> None:
    p = _command(sub, "expert", "expert demonstrations for a spec (trajectory npz)",
                 "Run an optimal controller from uniform points of the initial cells on the "
                 "true kernel and write the runs that satisfy the task as a trajectory npz "
                 "(docs/formats.md).  The expert is the DP policy of the task on its state "
                 "grid refined --refine times per axis: it maximises the abstract "
                 "probability of satisfying the formula, then (among ties, or within "
                 "--tolerance) minimises the input energy.")
    p.add_argument("spec", metavar="SPEC", help="the task spec")
    p.add_argument("-o", "--output", required=True, metavar="D.npz",
                   help="the trajectory file to write (atomically; refused if it exists, "
                        "unless --force)")
    _force(p)
    p.add_argument("--episodes", type=int, default=100, metavar="N",
                   help="expert runs (only those that satisfy the task are written)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed of the runs (default: 0)")
    p.add_argument("--refine", default="2", metavar="R or R1,R2,...",
                   help="refinement of the state grid per axis for the expert's DP")
    p.add_argument("--tolerance", type=float, default=0.0, metavar="T",
                   help="partitions whose failure probability is within a factor 1 + T of "
                        "the smallest count as optimal; the least-energy one is applied "
                        "(default: 0, only ties)")
    p.set_defaults(run=lambda a: _lazy("imitate", "run_expert")(
        a.spec, a.output, a.episodes, a.seed, a.refine, a.tolerance, a.force))


def _add_imitate(sub: Sub) -> None:
    p = _command(sub, "imitate", "train one network on expert data (imitation, Alg. 6 line 1)",
                 "Fit a ReLU network from states to inputs on a trajectory npz by supervised "
                 "learning (torch, Adam, mean squared error; whole runs held out for "
                 "validation) and write it as ONNX (VNN-COMP conventions).  Nothing about "
                 "the network is certified.")
    p.add_argument("data", metavar="D.npz", help="the trajectory file (docs/formats.md)")
    p.add_argument("--spec", required=True, metavar="SPEC",
                   help="the spec the data belongs to (n and m are checked)")
    p.add_argument("--hidden", default="64,64", metavar="H1,H2,...",
                   help="hidden layer widths")
    p.add_argument("-o", "--output", required=True, metavar="NET.onnx",
                   help="the ONNX file to write (atomically; refused if it exists, unless "
                        "--force)")
    _force(p)
    p.add_argument("--epochs", type=int, default=200, metavar="E", help="passes over the data")
    p.add_argument("--batch", type=int, default=256, metavar="B", help="mini-batch size")
    p.add_argument("--lr", type=float, default=1e-3, metavar="LR", help="Adam learning rate")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed (initialisation, batches, validation split; "
                        "default: 0)")
    p.set_defaults(run=lambda a: _lazy("imitate", "run_imitate")(
        a.data, a.spec, a.hidden, a.output, a.epochs, a.seed, a.lr, a.batch, a.force))


def _add_adapt(sub: Sub) -> None:
    p = _command(sub, "adapt", "refine the state grid until the proved bound reaches p (Alg. 7)",
                 "Round by round: plan on the grids (Σ̂ and the DP), fine-tune the networks "
                 "the plan needs from the nearest networks of the previous round (round 0: "
                 "the library's, which it keeps; Alg. 5), certify them, have the trusted "
                 "checker verify the certificate and prove the IMDP bound; stop when the "
                 "proved min sound_lower over the initial cells reaches --target, else "
                 "halve the state axes where the IMDP gap weighs most on the initial cells "
                 "and go on.  Write the kept round's spec, library and record to "
                 "OUT/spec.toml, OUT/library and OUT/adapt.json, re-verified and "
                 "re-proved there.  Exit 0 when that proved bound reaches the target, 1 "
                 "otherwise (the outputs are written either way and state what was "
                 "proved).")
    p.add_argument("spec", metavar="SPEC", help="the task spec")
    p.add_argument("--library", required=True, metavar="LIB",
                   help="a library on the spec's grids: the networks new ones start from")
    p.add_argument("--target", required=True, type=float, metavar="p",
                   help="the probability the proved min sound_lower over the initial cells "
                        "must reach")
    p.add_argument("--max-rounds", type=int, default=3, metavar="R",
                   help="rounds, the first on the spec's own grids")
    p.add_argument("-o", "--output", required=True, metavar="OUT",
                   help="the folder for the final spec, library and record, written as a "
                        "whole at the end (refused if it exists, unless --force)")
    _force(p, "an existing OUT as a whole, with everything in it")
    _alg6(p)
    p.add_argument("--episodes", type=int, default=80, metavar="N",
                   help="PPO fine-tuning episodes per new network (Alg. 5)")
    _workers(p)
    p.set_defaults(run=lambda a: _lazy("adapt", "run_adapt")(
        a.spec, a.library, a.target, a.max_rounds, a.output, a.imitation, a.nearest,
        a.episodes, a.workers, a.force))


def _lazy(module: str, name: str) -> Callable[..., int]:
    """A command implementation, imported only when the command runs (fast --help)."""
    import importlib

    return getattr(importlib.import_module(f"nsverify.commands.{module}"), name)  # type: ignore[no-any-return]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="nsverify",
        description="Verified neurosymbolic motion and task planning for BLTL/scLTL tasks.",
        epilog=DOCS)
    parser.add_argument("--version", action="version", version=f"nsverify {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_abstract(sub)
    _add_adapt(sub)
    _add_bound(sub)
    _add_check_certificate(sub)
    _add_check_library(sub)
    _add_demo(sub)
    _add_dfa(sub)
    _add_expert(sub)
    _add_imitate(sub)
    _add_import_export(sub)
    _add_keygen(sub)
    _add_plan(sub)
    _add_random_library(sub)
    _add_simulate(sub)
    _add_spec(sub)
    _add_train(sub)
    _add_verify_plan(sub)
    return parser


def _run_dfa(args: argparse.Namespace) -> int:
    from nsverify.commands.dfa import run_dfa

    return run_dfa(args.formula, json_out=args.json, dot_out=args.dot, props=args.props,
                   letters=args.letters, output=args.output, force=args.force)


def _run_demo(args: argparse.Namespace) -> int:
    from nsverify.commands.demo import run_demo

    return run_demo(args.specs, args.out, args.quick, args.train, args.force)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI with ``argv`` (default ``sys.argv[1:]``) and return the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help, --version, or a usage error (status 2)
        return int(exc.code) if isinstance(exc.code, int) else 2
    if args.command is None:
        parser.print_help()
        return 2
    try:
        return int(args.run(args))
    except NsverifyError as exc:
        print(exc.diagnostics(), file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt as exc:  # Interrupted says what was saved
        print(str(exc) or "interrupted", file=sys.stderr)
        return 130
    except MemoryError as exc:
        print(_out_of_memory(exc), file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        print(_missing_module(exc), file=sys.stderr)
        return 2
    except Exception as exc:
        print(_internal_error(exc), file=sys.stderr)
        return 3


def _out_of_memory(exc: MemoryError) -> str:
    from nsverify.resources import available_bytes, format_bytes

    detail = f" ({_short(str(exc))})" if str(exc) else ""
    return (f"error: out of memory{detail}; {format_bytes(available_bytes())} is available "
            "(MemAvailable)\nhint: the input is too large for this machine: use a coarser "
            "grid, fewer partitions or entries, a shorter horizon or fewer episodes.")


#: Optional packages a command may need, and the extra of nsverify that installs each.
EXTRAS = {"distributed": "distributed", "dask": "distributed", "stormpy": "peers",
          "spot": "peers", "stable_baselines3": "peers"}


def _missing_module(exc: ModuleNotFoundError) -> str:
    """A package this command needs is not installed: say which, and how to install it."""
    name = (exc.name or "").split(".")[0]
    extra = EXTRAS.get(name)
    how = (f"pip install 'nsverify[{extra}]'" if extra else
           "reinstall nsverify (pip install .), which installs its dependencies")
    return (f"error: this command needs the Python package {name or str(exc)!r}, which is "
            f"not installed\nhint: {how}")


def _internal_error(exc: Exception) -> str:
    return (f"internal error (a bug in nsverify): {type(exc).__name__}: {_short(str(exc))}\n"
            "Please report it, with the command line that caused it.")


def _short(text: str, limit: int = 300) -> str:
    text = " ".join(text.split())
    return text if len(text) <= limit else text[:limit] + "..."


def entry_point() -> None:
    sys.exit(main())

