"""A local S3-compatible server for the test suite: moto's, on 127.0.0.1, with a bucket.

    tools/.venv-s3/bin/python tools/s3_server.py --bucket pbrl-test

prints `PORT ACCESS_KEY_ID SECRET_ACCESS_KEY` (one line) once the bucket exists, then serves
until its stdin is closed or it is killed. Requests are authenticated as AWS does it (moto's
IAM enforcement): only that key pair, which has every permission, is accepted; any other gets
InvalidAccessKeyId or SignatureDoesNotMatch. `get PREFIX DIR` instead downloads every object under PREFIX into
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
    # The first three requests (making the user below) are let through unauthenticated;
    # every later one must be signed with that user's keys.
    os.environ["INITIAL_NO_AUTH_ACTION_COUNT"] = "3"
    from moto.server import ThreadedMotoServer

    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    _, port = server.get_host_and_port()
    endpoint = f"http://127.0.0.1:{port}"
    iam = boto3.client("iam", endpoint_url=endpoint, aws_access_key_id="setup", aws_secret_access_key="setup", region_name="us-east-1")
    iam.create_user(UserName="pbrl")
    allow_all = '{"Version": "2012-10-17", "Statement": [{"Effect": "Allow", "Action": "*", "Resource": "*"}]}'
    iam.put_user_policy(UserName="pbrl", PolicyName="all", PolicyDocument=allow_all)
    key = iam.create_access_key(UserName="pbrl")["AccessKey"]
    key_id, secret = key["AccessKeyId"], key["SecretAccessKey"]
    c = boto3.client("s3", endpoint_url=endpoint, aws_access_key_id=key_id, aws_secret_access_key=secret, region_name="us-east-1")
    c.create_bucket(Bucket=a.bucket)
    print(port, key_id, secret, flush=True)
    sys.stdin.read()
    server.stop()


if __name__ == "__main__":
    main()
