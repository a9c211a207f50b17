"""Subprocess of tests/test_sweep.py: one process of a (multi-device / multi-process) sweep.

    python tests/sweep_two_process_worker.py SPEC.json DATA.npz OUT_DIR DEVICES \
        [COORDINATOR NUM_PROCESSES PROCESS_ID]

``DEVICES`` CPU devices are forced for this process (before JAX is imported). With a
coordinator, ``jax.distributed.initialize`` joins the processes into one sweep.
"""

import os
import sys


def main(argv) -> int:
    spec_path, data_path, out_dir, devices = argv[:4]
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from tests.helpers import xla_flags_without

    count = "--xla_force_host_platform_device_count"  # this process's; the suite's others stay
    os.environ["XLA_FLAGS"] = xla_flags_without(count, f"{count}={int(devices)}")
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    import jax

    if len(argv) > 4:
        coordinator, num_processes, process_id = argv[4], int(argv[5]), int(argv[6])
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(coordinator_address=coordinator,
                                   num_processes=num_processes, process_id=process_id,
                                   initialization_timeout=60)
    from jgppn.sweeps.sweep import run_sweep
    from jgppn.sweeps.sweep_spec import SweepSpec
    from jgppn.worlds.data import load_dataset

    spec = SweepSpec.from_file(spec_path)
    dataset = load_dataset(data_path)
    result = run_sweep(spec, out_dir, datasets={(dataset.mechanism, dataset.size): dataset},
                       progress=False)
    print(f"process {jax.process_index()}/{jax.process_count()} devices "
          f"{jax.device_count()} rows {len(result.rows)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
