import rehabpm

run = rehabpm.run_deployment(rehabpm.PAPER_DEPLOYMENT, duration_s=16.0)  # movement 1, on the twin
print(run.summary.status, "rms tracking error per joint (m):", run.summary.tracking.rms_error_m)
assert run.summary.status is rehabpm.RunStatus.COMPLETED, run.summary.fault
