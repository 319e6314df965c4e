# es_ray on AWS: `ray up cluster/cluster.yaml` (see cluster/README.md).
# Sized for the paper's layout: λ = 798 offspring on 399 training workers + 1 evaluation
# worker. 6 × c5.18xlarge (72 vCPU each) = 432 worker CPUs, plus 8 CPUs on the head.
cluster_name: es-ray

max_workers: 6                # upper bound on worker nodes (6 × 72 = 432 CPUs)
upscaling_speed: 1.0
idle_timeout_minutes: 10      # idle worker nodes go away after this

provider:
  type: aws
  region: us-west-2
  availability_zone: us-west-2a,us-west-2b
  cache_stopped_nodes: false  # terminate, do not stop, so idle nodes cost nothing

auth:
  ssh_user: ubuntu

available_node_types:
  head:
    # The head runs the es_ray command, the Driver actor and a few workers; its object
    # store holds one copy of the 1 GB noise table like every other node.
    resources: {CPU: 8}
    min_workers: 0
    max_workers: 0
    node_config:
      InstanceType: c5.4xlarge            # 16 vCPU, 32 GiB
      ImageId: ami-0a0e5d9c7acc336f1      # Ubuntu 22.04 LTS (us-west-2); use your region's
      # Runs should write to object storage (--out s3://YOUR-BUCKET/runs/NAME): the head needs
      # write access to the bucket, e.g. an instance profile of yours with s3:PutObject,
      # GetObject, ListBucket and DeleteObject on it:
      # IamInstanceProfile: {Arn: arn:aws:iam::ACCOUNT:instance-profile/es-ray-runs}
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3}
  cpu_worker:
    resources: {CPU: 72}
    min_workers: 0
    max_workers: 6
    node_config:
      InstanceType: c5.18xlarge           # 72 vCPU, 144 GiB
      ImageId: ami-0a0e5d9c7acc336f1
      InstanceMarketOptions:              # spot: es_ray survives lost workers and resumes runs
        MarketType: spot
      BlockDeviceMappings:
        - DeviceName: /dev/sda1
          Ebs: {VolumeSize: 100, VolumeType: gp3}

head_node_type: head

# This repository is copied to every node and installed from there.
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

# The dashboard listens on the head's loopback only: reach it with `ray dashboard cluster/cluster.yaml`
# (an SSH port-forward), never through an open port.
# Every node computes the same numbers (numerics.env: kernels capped at AVX2; README.md, "The
# same numbers on every node"): Ray's workers inherit what `ray start` was started with.
head_start_ray_commands:
  - ~/venv/bin/ray stop
  - ulimit -n 65536; set -a; . ~/es_ray/cluster/numerics.env; set +a; RAY_AUTH_MODE=token ~/venv/bin/ray start --head --port=6379 --object-manager-port=8076 --dashboard-host=127.0.0.1 --autoscaling-config=~/ray_bootstrap_config.yaml

worker_start_ray_commands:
  - ~/venv/bin/ray stop
  - ulimit -n 65536; set -a; . ~/es_ray/cluster/numerics.env; set +a; RAY_AUTH_MODE=token ~/venv/bin/ray start --address=$RAY_HEAD_IP:6379 --object-manager-port=8076
