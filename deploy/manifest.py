"""The Ray cluster on Kubernetes: a KubeRay `RayCluster` rendered from a profile's [cluster]
section, with the cluster's door (deploy/cluster.py) built in.

    python -m deploy.manifest --profile cluster --credentials runs/cluster > pounce-cluster.yaml

Renders four objects: a Secret with the credentials (the files `python -m deploy.cluster
credentials` makes: the CA, Ray's node pair and token, the Zenoh member pair), a
PersistentVolumeClaim for league_db's database folder (mounted on the head at /var/lib/pounce:
point league_db.db_url and blob_dir there), one ReadWriteMany claim for the run folder, mounted
on every pod at /opt/pounce/runs (the learners' checkpoints, so a learner Ray restarts on
another pod resumes; it needs a storage class that offers ReadWriteMany, e.g. NFS or CephFS),
and the RayCluster. Its head carries league_db's custom resource
(`pounce_league_db`), so league_db's actor lands where the volume is mounted; its worker group
asks for GPUs. Every Ray container gets token authentication and mutual TLS from the Secret,
and the head's dashboard listens on loopback. `python -m deploy.manifest --check FILE` validates
a rendered file offline: the RayCluster against KubeRay's published v1 schema
(deploy/kuberay/, from ray-operator v1.5.0's CRD), the core objects with kubernetes-validate.
No Kubernetes cluster runs here: the manifest is validated, never applied, in this repository.
"""

from __future__ import annotations

import argparse
import base64
import dataclasses
import json
import pathlib
import sys

from deploy import cluster as door
from services.common.config import ConfigError, from_mapping

SCHEMA = pathlib.Path(__file__).resolve().parent / "kuberay" / "raycluster-v1.schema.json"
KUBERNETES_VERSION = "1.33"
CREDENTIALS_MOUNT = "/etc/pounce/ray"
DB_MOUNT = "/var/lib/pounce"
RUNS_MOUNT = "/opt/pounce/runs"  # the image's checkout (Dockerfile) + runs/


@dataclasses.dataclass(frozen=True)
class ClusterSection:
    """[cluster] in a profile: the Kubernetes side of a Ray cluster for the league."""

    name: str = "pounce"
    namespace: str = "default"
    image: str = "pounce:cuda"
    """Built by the repository's Dockerfile (`--build-arg VARIANT=cuda` or `cpu`)."""
    ray_version: str = "2.60.0"
    head_cpus: int = 4
    head_memory_gi: int = 16
    db_volume_gi: int = 20
    """league_db's volume (its database and blobs), mounted on the head only."""
    runs_volume_gi: int = 50
    """The run folder's volume, shared by every pod (ReadWriteMany)."""
    runs_storage_class: str = ""
    """The storage class of the run folder's claim ("": the cluster's default, which must offer
    ReadWriteMany)."""
    gpu_workers: int = 1
    max_gpu_workers: int = 4
    gpus_per_worker: int = 1
    worker_cpus: int = 8
    worker_memory_gi: int = 32

    def __post_init__(self):
        if not self.name or not self.name.replace("-", "").isalnum() or self.name != self.name.lower():
            raise ValueError(f"cluster.name must be a lowercase DNS label, got {self.name!r}")
        if not 0 <= self.gpu_workers <= self.max_gpu_workers:
            raise ValueError("cluster: need 0 <= gpu_workers <= max_gpu_workers")
        if min(self.head_cpus, self.head_memory_gi, self.db_volume_gi, self.runs_volume_gi, self.worker_cpus,
               self.worker_memory_gi) < 1:
            raise ValueError("cluster: cpus, memory and the volume must be >= 1")


def _secret(cfg: ClusterSection, credentials: pathlib.Path) -> dict:
    door.node_env(credentials, {})  # raises when a credential is missing
    data = {name: base64.b64encode((credentials / name).read_bytes()).decode() for name in door.credential_files()}
    return {"apiVersion": "v1", "kind": "Secret", "type": "Opaque",
            "metadata": {"name": f"{cfg.name}-credentials", "namespace": cfg.namespace}, "data": data}


def _volume_claim(cfg: ClusterSection, suffix: str, size_gi: int, mode: str, storage_class: str = "") -> dict:
    spec = {"accessModes": [mode], "resources": {"requests": {"storage": f"{size_gi}Gi"}}}
    if storage_class:
        spec["storageClassName"] = storage_class
    return {"apiVersion": "v1", "kind": "PersistentVolumeClaim",
            "metadata": {"name": f"{cfg.name}-{suffix}", "namespace": cfg.namespace}, "spec": spec}


def _door_env() -> list[dict]:
    """The container side of deploy/cluster.node_env: the same variables, pointing at the Secret."""
    at = lambda name: f"{CREDENTIALS_MOUNT}/{name}"  # noqa: E731
    return [{"name": "RAY_AUTH_MODE", "value": "token"}, {"name": "RAY_AUTH_TOKEN_PATH", "value": at(door.TOKEN_FILE)},
            {"name": "RAY_USE_TLS", "value": "1"}, {"name": "RAY_TLS_CA_CERT", "value": at("ca.pem")},
            {"name": "RAY_TLS_SERVER_CERT", "value": at(f"{door.NODE_CERTIFICATE}.pem")},
            {"name": "RAY_TLS_SERVER_KEY", "value": at(f"{door.NODE_CERTIFICATE}.key")}]


def _container(cfg: ClusterSection, name: str, cpus: int, memory_gi: int, gpus: int, mounts: list[dict]) -> dict:
    resources = {"cpu": str(cpus), "memory": f"{memory_gi}Gi", **({"nvidia.com/gpu": str(gpus)} if gpus else {})}
    return {"name": name, "image": cfg.image, "env": _door_env(),
            "resources": {"limits": resources, "requests": resources},
            "volumeMounts": [{"name": "credentials", "mountPath": CREDENTIALS_MOUNT, "readOnly": True}, *mounts]}


def _ray_cluster(cfg: ClusterSection) -> dict:
    credentials = {"name": "credentials", "secret": {"secretName": f"{cfg.name}-credentials", "defaultMode": 0o400}}
    runs = {"name": "runs", "persistentVolumeClaim": {"claimName": f"{cfg.name}-runs"}}
    runs_mount = {"name": "runs", "mountPath": RUNS_MOUNT}
    head = {
        "rayStartParams": {"dashboard-host": "127.0.0.1", "num-cpus": str(cfg.head_cpus),
                           "resources": json.dumps(json.dumps({"pounce_league_db": 1}))},
        "template": {"spec": {
            "containers": [_container(cfg, "ray-head", cfg.head_cpus, cfg.head_memory_gi, 0,
                                      [{"name": "league-db", "mountPath": DB_MOUNT}, runs_mount])],
            "volumes": [credentials, runs, {"name": "league-db",
                                            "persistentVolumeClaim": {"claimName": f"{cfg.name}-league-db"}}]}},
    }
    workers = {
        "groupName": "gpu", "replicas": cfg.gpu_workers, "minReplicas": cfg.gpu_workers,
        "maxReplicas": cfg.max_gpu_workers,
        "rayStartParams": {"num-cpus": str(cfg.worker_cpus), "num-gpus": str(cfg.gpus_per_worker)},
        "template": {"spec": {
            "containers": [_container(cfg, "ray-worker", cfg.worker_cpus, cfg.worker_memory_gi, cfg.gpus_per_worker,
                                      [runs_mount])],
            "volumes": [credentials, runs]}},
    }
    return {"apiVersion": "ray.io/v1", "kind": "RayCluster",
            "metadata": {"name": cfg.name, "namespace": cfg.namespace},
            "spec": {"rayVersion": cfg.ray_version, "headGroupSpec": head, "workerGroupSpecs": [workers]}}


def render(cfg: ClusterSection, credentials: pathlib.Path) -> list[dict]:
    return [_secret(cfg, pathlib.Path(credentials)), _volume_claim(cfg, "league-db", cfg.db_volume_gi, "ReadWriteOnce"),
            _volume_claim(cfg, "runs", cfg.runs_volume_gi, "ReadWriteMany", cfg.runs_storage_class), _ray_cluster(cfg)]


def load_cluster(profile: pathlib.Path) -> ClusterSection:
    from deploy.profile import read_profile  # the profile loader (deploy.profile imports this module lazily too)

    return from_mapping(ClusterSection, read_profile(profile).get("cluster", {}), where="cluster")


def check(objects: list[dict]) -> list[str]:
    """Problems of rendered objects, offline: [] when the RayCluster fits KubeRay's schema and
    every core object fits Kubernetes' own."""
    import jsonschema
    import kubernetes_validate

    problems = []
    schema = json.loads(SCHEMA.read_text())
    for obj in objects:
        where = f"{obj.get('kind')}/{obj.get('metadata', {}).get('name')}"
        if obj.get("apiVersion") == "ray.io/v1":
            for err in jsonschema.Draft7Validator(schema).iter_errors(obj):
                problems.append(f"{where}: {'.'.join(str(p) for p in err.absolute_path)}: {err.message}")
        else:
            try:
                kubernetes_validate.validate(obj, KUBERNETES_VERSION, strict=True)
            except kubernetes_validate.ValidationError as err:
                problems.append(f"{where}: {'.'.join(str(p) for p in err.path)}: {err.message}")
    return problems


def main(argv=None) -> int:
    import yaml

    parser = argparse.ArgumentParser(prog="python -m deploy.manifest", description=__doc__.splitlines()[0])
    parser.add_argument("--profile", help="a profile with a [cluster] section (name or file)")
    parser.add_argument("--credentials", help="the folder of `python -m deploy.cluster credentials`")
    parser.add_argument("--check", metavar="FILE", help="validate a rendered manifest instead")
    args = parser.parse_args(argv)
    if args.check:
        objects = [o for o in yaml.safe_load_all(pathlib.Path(args.check).read_text()) if o]
    else:
        from deploy.profile import resolve

        if not args.profile or not args.credentials:
            parser.error("--profile and --credentials are needed to render")
        try:
            objects = render(load_cluster(resolve(args.profile)), pathlib.Path(args.credentials))
        except (ConfigError, FileNotFoundError) as err:
            print(f"manifest: {err}", file=sys.stderr)
            return 2
    problems = check(objects)
    for problem in problems:
        print(f"manifest: {problem}", file=sys.stderr)
    if problems:
        return 1
    if not args.check:
        yaml.safe_dump_all(objects, sys.stdout, sort_keys=False)
    else:
        print(f"{args.check}: {len(objects)} objects ok")
    return 0


if __name__ == "__main__":
    sys.exit(main())
