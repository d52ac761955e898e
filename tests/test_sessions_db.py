"""The sessions' database: its schema from the migrations, accounts, audit, settings, patients.

Every test uses a real SQLite file in ``tmp_path`` (no mock storage).
"""

from __future__ import annotations

import re
import tomllib
from datetime import UTC, datetime

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect, select

from rehabpm.patient import Patient
from rehabpm.patient.anthropometry import DE_LEVA_1996
from rehabpm.sessions import (
    DatabaseError,
    SessionsError,
    add_patient,
    audit_entries,
    authenticate,
    create_account,
    database_url,
    get_patient,
    get_setting,
    initialise,
    list_patients,
    list_programs,
    open_database,
    patient_model,
    set_password,
    set_setting,
)
from rehabpm.sessions.db import MIGRATIONS
from rehabpm.sessions.models import Account, Base, PatientRecord

HEAD_REVISION = max(p.name.split("_")[0] for p in (MIGRATIONS / "versions").glob("0*.py"))
"""The newest migration: each file is ``NNNN_what.py`` with ``revision = "NNNN"``."""


@pytest.fixture
def db(tmp_path):
    database = open_database(tmp_path / "clinic.db")
    yield database
    database.close()


def _differences(database, metadata) -> list:
    with database.engine.connect() as connection:
        context = MigrationContext.configure(connection, opts={"compare_type": True})
        return compare_metadata(context, metadata)


# --------------------------------------------------------------------------- #
# The schema
# --------------------------------------------------------------------------- #


def test_a_new_file_gets_every_table_and_the_migration_agrees_with_the_models(db, tmp_path):
    tables = set(inspect(db.engine).get_table_names())
    assert tables == set(Base.metadata.tables) | {"alembic_version"}
    assert len(Base.metadata.tables) == 12
    assert _differences(db, Base.metadata) == []
    # The comparison sees a difference when there is one: a column the migration lacks.
    altered = sa.MetaData()
    for table in Base.metadata.tables.values():
        table.to_metadata(altered)
    altered.tables["patients"].append_column(sa.Column("extra_note", sa.Text(), nullable=True))
    found = _differences(db, altered)
    assert [(d[0], d[3].name) for d in found] == [("add_column", "extra_note")]
    with db.engine.connect() as connection:
        assert connection.execute(sa.text("PRAGMA foreign_keys")).scalar() == 1
        assert connection.execute(sa.text("PRAGMA journal_mode")).scalar() == "wal"
        assert connection.execute(sa.text("PRAGMA busy_timeout")).scalar() == 5000
    assert db.data_dir == tmp_path / "clinic_data"


def test_reopening_an_existing_file_keeps_its_data(tmp_path):
    path = tmp_path / "clinic.db"
    with open_database(path) as first:
        add_patient(first, "P-0101", consent=True, by="ana")
    with open_database(path, create=False) as again:
        [patient] = list_patients(again)
        assert patient.code == "P-0101"
        assert patient.created_at.tzinfo is UTC  # aware UTC back from SQLite's text
        with again.engine.connect() as connection:
            version = connection.execute(sa.text("SELECT version_num FROM alembic_version"))
            assert version.scalar() == HEAD_REVISION


def test_create_false_refuses_a_missing_file_and_a_file_without_the_schema(tmp_path):
    with pytest.raises(DatabaseError, match="no such database"):
        open_database(tmp_path / "missing.db", create=False)
    assert not (tmp_path / "missing.db").exists()
    empty = tmp_path / "empty.db"
    empty.touch()
    with pytest.raises(DatabaseError, match=r"empty\.db: not a rehabpm database \(no schema"):
        open_database(empty, create=False)


def test_database_urls():
    assert database_url("postgresql+psycopg://u@h/rehabpm") == "postgresql+psycopg://u@h/rehabpm"
    assert database_url("a/b.db").startswith("sqlite:////")
    assert database_url(None).endswith("rehabpm/rehabpm.db")


def test_a_naive_time_is_refused(db):
    with pytest.raises(sa.exc.StatementError, match="naive datetime"):
        with db.session() as session:
            session.add(Account(username="x-naive", password_hash="h", role="therapist",
                                created_at=datetime(2025, 1, 1)))  # fmt: skip


# --------------------------------------------------------------------------- #
# Accounts, audit, settings
# --------------------------------------------------------------------------- #


def test_initialise_makes_the_engineer_once_and_imports_the_bundled_programs(db):
    made = initialise(db)
    assert made is not None
    username, password = made
    assert username == "engineer" and len(password) >= 16
    assert {p.name for p in list_programs(db)} >= {"knee_passive_short", "knee_rehab_basic"}
    assert initialise(db) is None
    account = authenticate(db, "engineer", password)
    assert account is not None and account.role == "engineer" and account.must_change_password
    assert account.password_hash.startswith("$argon2id$")
    assert password not in account.password_hash
    assert authenticate(db, "engineer", password + "x") is None
    assert authenticate(db, "nobody", password) is None
    set_password(db, "engineer", "a new secret")
    assert authenticate(db, "engineer", password) is None
    assert not authenticate(db, "engineer", "a new secret").must_change_password


def test_accounts_are_validated_and_an_inactive_one_cannot_log_in(db):
    _, password = create_account(db, "ana.t", "therapist", "therapist-pw", by="engineer")
    assert password == "therapist-pw"
    for args, field in (
        (("Ana", "therapist"), "username"), (("ana.t", "therapist"), "taken"),
        (("bea", "doctor"), "role"),
    ):  # fmt: skip
        with pytest.raises(SessionsError, match=field):
            create_account(db, *args, "long enough", by="engineer")
    with pytest.raises(SessionsError, match="at least 12"):
        create_account(db, "bea", "therapist", "short", by="engineer")
    assert authenticate(db, "ana.t", "therapist-pw") is not None
    with db.session() as session:
        session.scalar(select(Account).where(Account.username == "ana.t")).active = False
    assert authenticate(db, "ana.t", "therapist-pw") is None


def test_only_an_engineer_changes_settings_and_each_change_is_audited(db):
    create_account(db, "ana.t", "therapist", "therapist-pw", by="root")
    create_account(db, "eli.e", "engineer", "engineer-pw-1", by="root")
    assert get_setting(db, "deployment.patient_safety.force_limit_scale") == 1.0
    with pytest.raises(SessionsError, match="therapist; this needs a engineer"):
        set_setting(db, "robot", "paper", by="ana.t")
    with pytest.raises(SessionsError, match=r"seed: expected an integer"):
        set_setting(db, "seed", -1, by="eli.e")
    with pytest.raises(SessionsError, match="no bundled robot 'mars'"):
        set_setting(db, "robot", "mars", by="eli.e")
    with pytest.raises(SessionsError, match="no setting 'speed'"):
        set_setting(db, "speed", 2, by="eli.e")
    set_setting(db, "robot", "paper", by="eli.e", remote="127.0.0.1")
    assert get_setting(db, "robot") == "paper"
    latest = audit_entries(db)[0]
    assert (latest.username, latest.action, latest.target, latest.remote) == (
        "eli.e", "setting.change", "robot", "127.0.0.1")  # fmt: skip
    assert latest.detail == {"from": None, "to": "paper"}


# --------------------------------------------------------------------------- #
# Patients
# --------------------------------------------------------------------------- #


def test_a_patient_needs_consent_and_a_pseudonymised_code(db):
    with pytest.raises(SessionsError, match=r"^consent: "):
        add_patient(db, "P-0101", consent=False, by="ana")
    for code in ("Maria Lopez", "p-0101", "P-01", "PATIENT-0101"):
        with pytest.raises(SessionsError, match=r"^code: .*never a name"):
            add_patient(db, code, consent=True, by="ana")
    with pytest.raises(SessionsError, match=r"^base: no bundled patient 'athlete'"):
        add_patient(db, "P-0101", base="athlete", consent=True, by="ana")
    with pytest.raises(SessionsError, match="body_mass_kg"):
        add_patient(db, "P-0101", body_mass_kg=5.0, consent=True, by="ana")
    with pytest.raises(SessionsError, match=r"^sex: "):
        add_patient(db, "P-0101", sex="other", consent=True, by="ana")
    add_patient(db, "P-0101", consent=True, by="ana")
    with pytest.raises(SessionsError, match="exists already"):
        add_patient(db, "P-0101", consent=True, by="ana")
    with pytest.raises(SessionsError, match="no patient 'P-9999'"):
        get_patient(db, "P-9999")
    assert audit_entries(db)[0].action == "patient.add"


def test_the_stored_patient_file_has_the_code_and_anthropometrics_given(db):
    add_patient(db, "AB-12345", base="spastic_knee", body_mass_kg=82.5, height_m=1.81,
                sex="male", consent=True, by="ana")  # fmt: skip
    record = get_patient(db, "AB-12345")
    assert record.consent and record.consent_by == "ana" and record.consent_at.tzinfo is UTC
    raw = tomllib.loads(record.patient_toml)
    patient = Patient.from_mapping(raw)
    assert (patient.code, patient.body_mass_kg, patient.height_m, patient.sex) == (
        "AB-12345", 82.5, 1.81, "male")  # fmt: skip
    # The segments follow the new anthropometrics (de Leva's male table).
    shank = DE_LEVA_1996["male"]["shank"]
    assert patient.shank.length_m == pytest.approx(shank.length * 1.81)
    assert patient.shank.mass_kg == pytest.approx(shank.mass * 82.5)
    assert patient.spasticity is not None  # the rest of the preset is kept
    assert "P-0003" not in record.patient_toml  # the preset's own code is gone
    # patient_model is the same leg (no calibration accepted yet).
    model = patient_model(db, "AB-12345")
    assert model.shank.length_m == patient.shank.length_m
    assert str(model.source) == "database:AB-12345"
    with db.session() as session:
        assert session.scalar(select(sa.func.count()).select_from(PatientRecord)) == 1
    assert re.search(r'^code = "AB-12345"$', record.patient_toml, re.M)
