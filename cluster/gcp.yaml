# es_ray on Google Cloud: `ray up cluster/gcp.yaml` (see cluster/README.md).
# The same layout as cluster.yaml: 6 × n2-highcpu-80 worker nodes (80 vCPU each, 72 used
# by Ray so the OS and the object store keep some room) = 432 worker CPUs, plus 8 on the head.
cluster_name: es-ray

max_workers: 6
upscaling_speed: 1.0
idle_timeout_minutes: 10

provider:
  type: gcp
  region: us-west1
  availability_zone: us-west1-a
  project_id: your-gcp-project-id       # set this to your project

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    resources: {CPU: 8}
    min_workers: 0
    max_workers: 0
    node_config:
      machineType: n2-standard-16
      # Runs should write to object storage (--out gs://YOUR-BUCKET/runs/NAME): the head's
      # service account needs Storage Object Admin on that bucket (serviceAccounts: below).
      # serviceAccounts:
      #   - email: es-ray-runs@your-gcp-project-id.iam.gserviceaccount.com
      #     scopes: [https://www.googleapis.com/auth/cloud-platform]
      disks:
        - boot: true
          autoDelete: true
          type: PERSISTENT
          initializeParams:
            diskSizeGb: 100
            sourceImage: projects/ubuntu-os-cloud/global/images/family/ubuntu-2204-lts
  cpu_worker:
    resources: {CPU: 72}
    min_workers: 0
    max_workers: 6
    node_config:
      machineType: n2-highcpu-80
      disks:
        - boot: true
          autoDelete: true
          type: PERSISTENT
          initializeParams:
            diskSizeGb: 100
            sourceImage: projects/ubuntu-os-cloud/global/images/family/ubuntu-2204-lts
      scheduling:
        - preemptible: true                # es_ray survives lost workers and resumes runs

head_node_type: head

# Token authentication (RAY_AUTH_MODE=token, Ray >= 2.52): every node gets the token generated
# once on your machine by `ray get-auth-token --generate` (kept in ~/.ray/auth_token there, never
# in this repository); without it `ray up` stops at this mount. Jobs and clients without the
# token are refused (cluster/README.md: how to get and rotate it).
file_mounts:
  ~/es_ray: .
  ~/.ray/auth_token: ~/.ray/auth_token
rsync_exclude: [".git", ".venv", ".venv-ci", "runs"]

setup_commands:
  - chmod 600 ~/.ray/auth_token
  - grep -q RAY_AUTH_MODE ~/.bashrc || echo 'export RAY_AUTH_MODE=token' >> ~/.bashrc  # es_ray's commands too
  - sudo apt-get update -y && sudo apt-get install -y python3-venv python3-dev build-essential
  - test -d ~/venv || python3 -m venv ~/venv
  - ~/venv/bin/pip install --upgrade pip
  - ~/venv/bin/pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu
  - ~/venv/bin/pip install -e ~/es_ray
  - grep -q 'venv/bin/activate' ~/.bashrc || echo 'source ~/venv/bin/activate' >> ~/.bashrc

head_setup_commands: []
worker_setup_commands: []

# Dashboard on loopback only: `ray dashboard cluster/gcp.yaml` forwards it over SSH.
# Every node computes the same numbers (numerics.env: kernels capped at AVX2; README.md, "The
# same numbers on every node"): Ray's workers inherit what `ray start` was started with.
head_start_ray_commands:
  - ~/venv/bin/ray stop
  - ulimit -n 65536; set -a; . ~/es_ray/cluster/numerics.env; set +a; RAY_AUTH_MODE=token ~/venv/bin/ray start --head --port=6379 --object-manager-port=8076 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - ulimit -n 65536; set -a; . ~/es_ray/cluster/numerics.env; set +a; RAY_AUTH_MODE=token ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
