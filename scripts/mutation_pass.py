"""A mutation pass over the library: the losses, EFC and its k-means, the attributes, the heads,
the objective, the checks, the sampler, the indexing, the augmentation and the pretrained
loader.

Each mutation changes one expression of the library (a default, an operator, a sign, a
comparison); the pass applies it alone, runs the tests of that module and restores the file. A
mutation that no test notices *survives*: either a test is missing or the change is
equivalent. Run ``python scripts/mutation_pass.py`` from the repository root (about 30 minutes
on 2 cores); ``--only NAME`` runs one mutation. It prints one line per mutation and the count.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "longtail_contrast"


@dataclass(frozen=True)
class Mutation:
    name: str
    path: str  # relative to src/longtail_contrast
    old: str
    new: str
    tests: tuple[str, ...]


AMCL, FDCL = (
    (
        "tests/losses/test_amcl_oracle.py",
        "tests/losses/test_amcl_negatives.py",
        "tests/losses/test_amcl_properties.py",
        "tests/losses/test_amcl_state.py",
        "tests/losses/test_queue.py",
    ),
    (
        "tests/losses/test_fdcl_oracle.py",
        "tests/losses/test_fdcl_gradients.py",
        "tests/losses/test_fdcl_properties.py",
        "tests/losses/test_fdcl_inputs.py",
    ),
)
EFC = (
    "tests/clustering/test_efc_construction_and_update.py",
    "tests/clustering/test_efc_labels.py",
    "tests/clustering/test_efc_schedule_and_checkpoints.py",
    "tests/clustering/test_efc_stable_ids_and_stability.py",
    "tests/test_kmeans.py",
)
HEADS = (
    "tests/heads/test_heads_forward.py",
    "tests/heads/test_heads_precision_and_state.py",
    "tests/heads/test_heads_bad_input.py",
    "tests/heads/test_heads_attribute_loss.py",
)
OBJECTIVE = ("tests/test_objective.py",)
SHARDED_SEEDING = (
    "tests/test_distributed_efc.py::test_sharded_seeding_equals_one_process_bit_for_bit",
)
ATTRIBUTES = (
    "tests/attributes/test_prediction_error.py",
    "tests/attributes/test_collision_risk.py",
    "tests/attributes/test_state_complexity.py",
    "tests/attributes/test_state_categories.py",
    "tests/attributes/test_attributes_bad_input.py",
    "tests/attributes/test_tails.py",
    "tests/attributes/test_flat_attributes.py",
)

MUTATIONS = (
    # AMCL
    Mutation("amcl default temperature", "losses/amcl.py", "temperature: float = 0.07",
             "temperature: float = 0.1", AMCL),
    Mutation("amcl default weight temperature", "losses/amcl.py",
             "weight_temperature: float = 0.1", "weight_temperature: float = 0.2", AMCL),
    Mutation("amcl same-index exclusion off", "losses/amcl.py",
             "exclude_same_index: bool = True", "exclude_same_index: bool = False", AMCL),
    Mutation("amcl enqueue in eval mode", "losses/amcl.py", "if enqueue and self.training:",
             "if enqueue:", AMCL),
    Mutation("amcl positive unnormalised", "losses/amcl.py",
             "k = unit_vectors(key.to(dtype), dim=1)", "k = key.to(dtype)", AMCL),
    # FDCL
    Mutation("fdcl default alpha", "losses/fdcl.py", "alpha: float = 1 / 7",
             "alpha: float = 1 / 5", FDCL),
    Mutation("fdcl default focusing", "losses/fdcl.py", "focusing: float = 1.0",
             "focusing: float = 2.0", FDCL),
    Mutation("fdcl default temperature", "losses/fdcl.py", "temperature: float = 0.1",
             "temperature: float = 0.2", FDCL),
    Mutation("fdcl accepts label -2", "losses/fdcl.py", "if bool((labels < -1).any()):",
             "if bool((labels < -2).any()):", FDCL),
    # EFC and k-means
    Mutation("efc ids by increasing size", "clustering.py", "descending=True, stable=True",
             "descending=False, stable=True", EFC),
    Mutation("efc first write wins", "clustering.py", 'reduce="amax"', 'reduce="amin"', EFC),
    Mutation("efc clusters during the warm-up", "clustering.py",
             "if epoch < self.warmup_epochs or", "if epoch < self.warmup_epochs - 1 or", EFC),
    Mutation("efc off-schedule clustering", "clustering.py",
             "% self.recluster_every == 0", "% self.recluster_every != 1", EFC),
    Mutation("efc ARI sign", "metrics.py", "2.0 * (tp * tn - fn * fp)",
             "2.0 * (tp * tn + fn * fp)", EFC),
    Mutation("kmeans++ one candidate fewer", "kmeans.py",
             "num_candidates = 2 + int(math.log(num_clusters))",
             "num_candidates = 1 + int(math.log(num_clusters))", EFC),
    Mutation("kmeans++ farthest potential", "kmeans.py",
             "potentials = torch.minimum(closest,", "potentials = torch.maximum(closest,", EFC),
    Mutation("kmeans empty cluster takes the nearest point", "kmeans.py",
             "values, where = distances.topk(min(count, self.count))",
             "values, where = distances.topk(min(count, self.count), largest=False)", EFC),
    Mutation("kmeans assignment by the farthest centroid", "kmeans.py",
             "best, nearest = partial.min(dim=1)", "best, nearest = partial.max(dim=1)", EFC),
    # attribute heads
    Mutation("heads gate tanh", "heads.py", "return torch.sigmoid(self.gate(scene))",
             "return torch.tanh(self.gate(scene))", HEADS),
    Mutation("heads fused minus", "heads.py", "fused = context + gated.unsqueeze(1)",
             "fused = context - gated.unsqueeze(1)", HEADS),
    Mutation("heads scene max", "heads.py", "        return context.mean(dim=1)",
             "        return context.amax(dim=1)", HEADS),
    # attributes
    Mutation("attributes forward difference velocity", "attributes/measures.py",
             "velocity = torch.cat([step[..., :1, :], step], dim=-2)",
             "velocity = torch.cat([step, step[..., -1:, :]], dim=-2)", ATTRIBUTES),
    Mutation("attributes contact floor squared twice", "attributes/measures.py",
             "floor = contact_distance**2", "floor = contact_distance**4", ATTRIBUTES),
    Mutation("attributes complexity weights swapped", "attributes/measures.py",
             "alpha * components.max_jerk + beta * components.max_yaw_rate",
             "beta * components.max_jerk + alpha * components.max_yaw_rate", ATTRIBUTES),
    # objective
    Mutation("objective lambda 1 = 0.5", "objective.py",
             "lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)",
             "lambdas: tuple[float, float, float] = (0.5, 1.0, 0.1)", OBJECTIVE),
    Mutation("objective lambda 2 = 0.5", "objective.py",
             "lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)",
             "lambdas: tuple[float, float, float] = (1.0, 0.5, 0.1)", OBJECTIVE),
    Mutation("objective lambda 3 = 0.5", "objective.py",
             "lambdas: tuple[float, float, float] = (1.0, 1.0, 0.1)",
             "lambdas: tuple[float, float, float] = (1.0, 1.0, 0.5)", OBJECTIVE),
    Mutation("objective FDCL during the warm-up by default", "objective.py",
             "fdcl_during_warmup: bool = False", "fdcl_during_warmup: bool = True", OBJECTIVE),
    Mutation("objective default momentum", "objective.py",
             "momentum: tuple[float, float] = (0.95, 0.999)",
             "momentum: tuple[float, float] = (0.9, 0.999)", OBJECTIVE),
    Mutation("objective fuse ignores valid", "objective.py",
             "return self.attribute_heads(context, valid=valid)",
             "return self.attribute_heads(context)", OBJECTIVE),
    Mutation("objective FDCL key projected twice", "objective.py",
             "if second is view and self.projection is not None:",
             "if self.projection is not None:", OBJECTIVE),
    # written since the pass was made: k-means on shards and its running sums, the helpers,
    # the checks, the sampler, the indexing, the augmentation, the pretrained loader
    Mutation("kmeans sharded draws in local positions", "kmeans.py",
             "picks[mine] = points.offset + local.clamp(max=points.count - 1)",
             "picks[mine] = local.clamp(max=points.count - 1)", SHARDED_SEEDING),
    Mutation("kmeans moved points stay in their old sum", "kmeans.py",
             "sums.index_add_(0, nearest[moved], moving).index_add_(0, left[moved], moving, "
             "alpha=-1)", "sums.index_add_(0, nearest[moved], moving)", EFC),
    Mutation("kmeans moved points stay in their old count", "kmeans.py",
             "counts -= torch.bincount(left[moved], minlength=k)",
             "counts -= 0 * torch.bincount(left[moved], minlength=k)", EFC),
    Mutation("scaling bound 2^31", "_scaling.py", "SAFE_EXPONENT = 32", "SAFE_EXPONENT = 31",
             ("tests/test_scaling.py",)),
    Mutation("masked logits without the dummy row", "losses/_masked.py",
             'float("-inf"), 0.0)', 'float("-inf"), float("-inf"))',
             (*AMCL, *FDCL, "tests/losses/test_masked.py")),
    Mutation("mlp last layer not zeroed", "_layers.py", "    if zero_last:", "    if False:",
             ("tests/augment/test_augmenter.py",)),
    Mutation("connected zero through the sum", "checks.py",
             "return (tensor.reshape(-1)[:1] * 0).sum()", "return tensor.sum() * 0",
             ("tests/test_checks.py",)),
    Mutation("check_count takes floats", "checks.py",
             "if isinstance(value, bool) or not isinstance(value, numbers.Integral):",
             "if isinstance(value, bool):", ("tests/test_checks.py",)),
    Mutation("subset means over the complement", "metrics.py", "count = int(mask.sum())",
             "count = int((~mask).sum())", ("tests/test_metrics.py",)),
    Mutation("last valid step is the first", "attributes/_kinematics.py",
             "return torch.where(valid, steps, -1).amax(dim=-1)",
             "return torch.where(valid, steps, -1).amin(dim=-1)",
             (*ATTRIBUTES, "tests/test_metrics.py")),
    Mutation("constant velocity ignores the step before last", "attributes/flat.py",
             "(history_valid[:, -1] & history_valid[:, -2])", "history_valid[:, -1]",
             ATTRIBUTES),
    Mutation("sampler weights by cluster size", "samplers.py",
             "return 1.0 / sizes[group_of_sample].to(torch.float64)",
             "return sizes[group_of_sample].to(torch.float64)", ("tests/test_samplers.py",)),
    Mutation("agent offsets shifted by a scene", "indexing.py",
             "offsets[1:] = counts.long().cumsum(0)", "offsets[:-1] = counts.long().cumsum(0)",
             ("tests/test_indexing.py",)),
    Mutation("augmentation drops the last point", "augment/functional.py",
             "keep = keep | _last_valid(valid)", "keep = keep", ("tests/augment/test_augment.py",)),
    Mutation("pretrained accepts tensors it does not have", "integrations/pretrained.py",
             "if missing or unexpected:", "if missing:",
             ("tests/integrations/test_pretrained.py",)),
)  # fmt: skip


def run(mutation: Mutation) -> bool:
    """Apply ``mutation``, run its tests, restore the file; whether a test failed."""
    path = SRC / mutation.path
    original = path.read_text()
    if original.count(mutation.old) != 1:
        raise SystemExit(f"{mutation.name}: expected one {mutation.old!r} in {mutation.path}")
    path.write_text(original.replace(mutation.old, mutation.new))
    try:
        command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider",
                   *mutation.tests]  # fmt: skip
        result = subprocess.run(command, cwd=ROOT, capture_output=True, text=True, check=False)
    finally:
        path.write_text(original)
    return result.returncode != 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="run the mutation of this name")
    args = parser.parse_args()
    chosen = [m for m in MUTATIONS if args.only in (None, m.name)]
    if not chosen:
        raise SystemExit(f"no mutation named {args.only!r}")
    survivors = []
    for mutation in chosen:
        killed = run(mutation)
        print(f"{'killed ' if killed else 'SURVIVED'}  {mutation.name}", flush=True)
        if not killed:
            survivors.append(mutation.name)
    print(f"{len(chosen)} mutations, {len(chosen) - len(survivors)} killed, "
          f"{len(survivors)} survived: {', '.join(survivors) or 'none'}")  # fmt: skip


if __name__ == "__main__":
    main()
