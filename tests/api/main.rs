//! Integration tests over real HTTP on loopback, against a real SQLite file in a temp dir.

mod helpers;

mod auth;
mod cine;
mod edge_models;
mod frames;
mod jobs;
mod limits;
mod openapi;
mod photron;
mod recordings;
mod results;
mod tar_uploads;
mod video;
mod web;
