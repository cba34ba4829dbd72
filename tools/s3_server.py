"""A local S3-compatible server for the test suite: moto's, on 127.0.0.1, with a bucket.

    tools/.venv-s3/bin/python tools/s3_server.py --bucket pbrl-test

prints the port it listens on (one line) once the bucket exists, then serves until its stdin
is closed or it is killed. `get PREFIX DIR` instead downloads every object under PREFIX into
DIR (what the tests compare with a local store), with AWS_ENDPOINT_URL naming the server.
"""
import argparse
import os
import sys


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd")
    ap.add_argument("--bucket", default="pbrl-test")
    get = sub.add_parser("get")
    get.add_argument("prefix")
    get.add_argument("dir")
    a = ap.parse_args()
    import boto3

    if a.cmd == "get":
        c = boto3.client("s3", endpoint_url=os.environ["AWS_ENDPOINT_URL"], region_name="us-east-1")
        pages = c.get_paginator("list_objects_v2").paginate(Bucket=a.bucket, Prefix=a.prefix.rstrip("/") + "/")
        n = 0
        for page in pages:
            for o in page.get("Contents", []):
                rel = o["Key"][len(a.prefix.rstrip("/")) + 1:]
                dest = os.path.join(a.dir, rel)
                os.makedirs(os.path.dirname(dest), exist_ok=True)
                c.download_file(a.bucket, o["Key"], dest)
                n += 1
        print(n)
        return
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    _, port = server.get_host_and_port()
    c = boto3.client("s3", endpoint_url=f"http://127.0.0.1:{port}", aws_access_key_id="test", aws_secret_access_key="test", region_name="us-east-1")
    c.create_bucket(Bucket=a.bucket)
    print(port, flush=True)
    sys.stdin.read()
    server.stop()


if __name__ == "__main__":
    main()
