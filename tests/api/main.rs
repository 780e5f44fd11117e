//! Integration tests over real HTTP on loopback, against a real SQLite file in a temp dir
//! (and, in `postgres`, a real PostgreSQL server).

mod helpers;
#[path = "../common/postgres.rs"]
mod postgres;

mod auth;
mod cine;
mod edge_models;
mod frames;
mod jobs;
mod limits;
mod openapi;
mod photron;
mod postgres_backend;
mod recordings;
mod results;
mod tar_uploads;
mod video;
mod web;
