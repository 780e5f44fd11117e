//! Integration tests over real HTTP on loopback, against a real SQLite file in a temp dir
//! (and, in `postgres_backend`, a real PostgreSQL server; in `object_store`, a real
//! S3-compatible one).

mod helpers;
#[path = "../common/postgres.rs"]
mod postgres;
#[path = "../common/s3.rs"]
mod s3;

mod auth;
mod cine;
mod edge_models;
mod frames;
mod jobs;
mod labs;
mod limits;
mod object_store;
mod openapi;
mod photron;
mod postgres_backend;
mod recordings;
mod results;
mod tar_uploads;
mod video;
mod web;
