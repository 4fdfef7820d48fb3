# SLURM through submitit (pip install -e '.[cluster]'): one SLURM job per run of the sweep.
#   vnqp -m hydra/launcher=slurm hydra.launcher.partition=gpu gait=trot,bound
# Keys are hydra-submitit-launcher's SlurmQueueConf (a typo fails at start); override any
# on the command line. Set tasks_per_node/nodes > 1 for one run over several processes:
# every task runs the job and vnqp calls jax.distributed.initialize from SLURM's variables
# (docs/sweeps.md, "Scaling"); the run directory must then be on a shared filesystem.
defaults:
  - submitit_slurm

partition: null        # e.g. gpu
account: null
qos: null
nodes: 1
tasks_per_node: 1      # processes per node; one process drives all its node's GPUs
gpus_per_node: 1
cpus_per_task: 16
mem_gb: 64
timeout_min: 240
array_parallelism: 16  # runs of the sweep queued at once
max_num_timeout: 0     # resubmissions after a timeout (runs resume from their directory)
setup: null            # shell lines before srun, e.g. ["source .venv/bin/activate"]
additional_parameters: {}
