"""A plain fmpy host for the FMU tests, run in a fresh subprocess that never imports the
core (so the FMUs use their bundled copy). Reads a JSON job on argv[1], writes results to
argv[2] (JSON) and argv[3] (npz). Exits 0 whatever the FMUs report.

Job: {"fmus": {name: path}, "params": {name: {var: value}}, "record": {name: [signals]},
      "inputs": {name: {signal: [values]}}, "h": s, "steps": n, "t0": s,
      "connect": [[src, output, dst, input], ...] (optional; copied once after
      initialisation, then per step: "jacobi" (default) steps every instance and then
      copies all; "gauss-seidel" steps the instances in "order", copying each one's inputs
      just before its step),
      "snapshot_at": k (optional), "bad_input_at": [k, name, signal, index, value] (optional)}
"""

import json
import sys

import numpy as np

from orchestrator.fmi import FMUError, Instance


def main(job_file, out_json, out_npz):
    job = json.load(open(job_file))
    if job.get("preimport_numba"):
        import numba  # noqa: F401  (the FMU's generic-CPU cache can no longer be used)
    h, steps, t0 = job["h"], job["steps"], job.get("t0", 0.0)
    result = {"status": "completed", "error": None, "messages": {}}
    arrays = {}
    insts = {}
    try:
        for name, path in job["fmus"].items():
            insts[name] = Instance(path, name)
        for name, inst in insts.items():   # like libcosim: all enter initialisation mode
            params = {k: np.asarray(v) for k, v in job.get("params", {}).get(name, {}).items()}
            inst.enter_initialization(t0)
            for k, v in params.items():
                inst.set(k, v)
        ports = {n: insts[n].port(*sigs) for n, sigs in job["record"].items()}
        in_ports = {}
        for n, sigs in job.get("inputs", {}).items():
            for sig, vals in sigs.items():
                p = insts[n].port(sig)
                p.values[:] = vals
                insts[n].set_port(p)
                in_ports[(n, sig)] = p
        links = [(insts[a].port(o), insts[b], insts[b].port(i))
                 for a, o, b, i in job.get("connect", [])]
        srcs = [insts[a] for a, _, _, _ in job.get("connect", [])]

        def transfer():
            for (src_port, dst, dst_port), src in zip(links, srcs):
                dst_port.values[:] = src.get_port(src_port)
                dst.set_port(dst_port)

        def transfer_into(name):
            for (src_port, dst, dst_port), src in zip(links, srcs):
                if dst is insts[name]:
                    dst_port.values[:] = src.get_port(src_port)
                    dst.set_port(dst_port)

        for _ in insts:                      # propagate initial outputs, then leave
            transfer()
        for inst in insts.values():
            inst.exit_initialization()
        transfer()
        gauss_seidel = job.get("algorithm", "jacobi") == "gauss-seidel"
        order = job.get("order", list(insts))
        rec = {n: [insts[n].get_port(p).copy()] for n, p in ports.items()}
        bad = job.get("bad_input_at")
        for k in range(steps):
            t = t0 + k * h
            if bad and k == bad[0]:           # one input element goes bad at step k
                n, sig, i, v = bad[1:]
                p = in_ports.get((n, sig)) or insts[n].port(sig)
                p.values[i] = v
                insts[n].set_port(p)
            if gauss_seidel:
                for name in order:
                    transfer_into(name)
                    insts[name].do_step(t, h)
            else:
                for inst in insts.values():
                    inst.do_step(t, h)
                transfer()
            for n, p in ports.items():
                rec[n].append(insts[n].get_port(p).copy())
        for n, r in rec.items():
            arrays[n] = np.array(r)
    except FMUError as exc:
        result.update(status="failed", error=str(exc), error_status=exc.status,
                      error_instance=exc.instance, error_time=exc.time)
    finally:
        for name, inst in insts.items():
            result["messages"][name] = inst.messages()
            inst.close()
    np.savez(out_npz, **arrays)
    json.dump(result, open(out_json, "w"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(*sys.argv[1:4]))
