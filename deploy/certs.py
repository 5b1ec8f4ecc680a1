"""Credentials for several hosts: a CA and member certificates, made with openssl.

    python -m deploy.certs runs/certs --ip 10.0.0.1 --ip 10.0.0.2 --dns hub.example
    python -m deploy.certs runs/certs --name stranger     # one more certificate from the same CA

Writes `ca.pem` / `ca.key` (once; reused when present) and `<name>.pem` / `<name>.key` whose
common name is `<name>` (default `pounce-member`, what the hub router's `zenoh.acl_common_names`
allows on a Ray cluster) and whose subjectAltName lists every host address a router
listens on (TLS checks the name it dials) plus 127.0.0.1. Copy `ca.pem` and the member pair to
every host; keep `ca.key` on the machine that makes certificates.
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys


def _openssl(*args: str):
    done = subprocess.run(["openssl", *args], capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"openssl {args[0]} failed: {done.stderr.strip()}")


def make(directory: pathlib.Path, name: str = "pounce-member", ips=(), dns=(), days: int = 825) -> dict[str, str]:
    directory.mkdir(parents=True, exist_ok=True)
    ca_pem, ca_key = directory / "ca.pem", directory / "ca.key"
    if not ca_pem.is_file():
        _openssl("req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", str(ca_key), "-out", str(ca_pem),
                 "-days", str(days), "-subj", "/CN=pounce-ca")
        ca_key.chmod(0o600)
    key, csr, pem = directory / f"{name}.key", directory / f"{name}.csr", directory / f"{name}.pem"
    _openssl("req", "-newkey", "rsa:2048", "-nodes", "-keyout", str(key), "-out", str(csr), "-subj", f"/CN={name}")
    key.chmod(0o600)
    san = ",".join([f"IP:{ip}" for ip in ("127.0.0.1", *ips)] + [f"DNS:{d}" for d in ("localhost", *dns)])
    ext = directory / f"{name}.ext"
    ext.write_text(f"subjectAltName={san}\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature,keyEncipherment\n"
                   "extendedKeyUsage=serverAuth,clientAuth\n")
    _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca_pem), "-CAkey", str(ca_key), "-CAcreateserial",
             "-out", str(pem), "-days", str(days), "-extfile", str(ext))
    csr.unlink()
    ext.unlink()
    return {"ca": str(ca_pem), "certificate": str(pem), "private_key": str(key)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("directory")
    parser.add_argument("--name", default="pounce-member", help="the certificate's common name")
    parser.add_argument("--ip", action="append", default=[], help="a host address routers listen on")
    parser.add_argument("--dns", action="append", default=[], help="a host name routers listen on")
    args = parser.parse_args(argv)
    paths = make(pathlib.Path(args.directory), args.name, args.ip, args.dns)
    for k, v in paths.items():
        print(f"{k:12s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
