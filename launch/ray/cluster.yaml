# Ray cluster for `collector=ray` on machines you already run (Ray's on-premise "local"
# provider; `ray up launch/ray/cluster.yaml`). Fill in the private addresses of your nodes.
# Security (docs/scaling.md): every node must sit on a private network that only the cluster
# can reach; the head's ports (6379 GCS, 8265 dashboard/job API, 10001 client) must never be
# reachable from outside. The dashboard stays bound to 127.0.0.1 here; reach it through an
# SSH tunnel (`ray dashboard launch/ray/cluster.yaml`) if you need it.
cluster_name: cramp

provider:
  type: local
  head_ip: 10.0.0.1            # private address of the head node (the learner runs here)
  worker_ips: [10.0.0.2, 10.0.0.3]

auth:
  ssh_user: cramp              # the launcher uses SSH only; no job API is involved
  # ssh_private_key: ~/.ssh/id_ed25519

max_workers: 2
upscaling_speed: 1.0
idle_timeout_minutes: 30

# The cramp checkout must exist at the same path on every node, with the venv installed
# (`make test` or `pip install -e ".[ray]"`), so the env factory and policy unpickle there.
setup_commands:
  - cd ~/cramp && .venv/bin/python -c "import cramp, ray"

head_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536; ~/cramp/.venv/bin/ray start --head --port=6379
    --node-ip-address=$(hostname -I | awk '{print $1}')
    --dashboard-host=127.0.0.1 --include-dashboard=false
    --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ray stop
  - >-
    ulimit -n 65536; ~/cramp/.venv/bin/ray start --address=$RAY_HEAD_IP:6379
    --node-ip-address=$(hostname -I | awk '{print $1}')
