// Unit tests of message handling; the socket is not opened (receive() is fed directly).
import assert from 'node:assert/strict';
import { test } from 'node:test';
import { FrameStream } from '../src/FrameStream.js';

function collect( stream ) {

	const seen = [];
	for ( const type of [ 'rig', 'frame', 'sentence' ] ) stream.addEventListener( type, ( e ) => seen.push( [ type, e.detail ] ) );
	return seen;

}

const rig = JSON.stringify( { type: 'rig', version: 1, agent: 'a', profile: 'emotion', fps: 30, targets: [ 'happy', 'mouthOpen' ] } );
const frame = ( seq, weights = [ 0, 0 ] ) => JSON.stringify( { type: 'frame', seq, t: seq / 30, utterance: null, weights } );

test( 'frames pass in increasing seq and only after a rig', () => {

	const stream = new FrameStream( { url: 'ws://unused' } );
	const seen = collect( stream );
	stream.receive( frame( 0 ) );
	stream.receive( rig );
	stream.receive( frame( 1 ) );
	stream.receive( frame( 1 ) );
	stream.receive( frame( 0 ) );
	stream.receive( frame( 2, [ 0 ] ) );
	stream.receive( frame( 3 ) );
	assert.deepEqual( seen.map( ( [ type, d ] ) => type === 'frame' ? d.seq : type ), [ 'rig', 1, 3 ] );
	assert.deepEqual( stream.dropped, { stale: 2, malformed: 2 } );
	assert.equal( stream.state, 'live' );

} );

test( 'a new rig lets seq start over', () => {

	const stream = new FrameStream( { url: 'ws://unused' } );
	const seen = collect( stream );
	stream.receive( rig );
	stream.receive( frame( 500 ) );
	stream.receive( rig );
	stream.receive( frame( 0 ) );
	assert.deepEqual( seen.filter( ( [ t ] ) => t === 'frame' ).map( ( [ , d ] ) => d.seq ), [ 500, 0 ] );

} );

test( 'garbage is counted and ignored', () => {

	const stream = new FrameStream( { url: 'ws://unused' } );
	const seen = collect( stream );
	for ( const junk of [ 'not json', 'null', '42', '{"type":"rig","targets":[1]}', '{"type":"later"}', 'x'.repeat( FrameStream.MAX_MESSAGE_CHARS + 1 ) ] ) stream.receive( junk );
	stream.receive( new ArrayBuffer( 4 ) );
	assert.equal( seen.length, 0 );
	assert.equal( stream.dropped.malformed, 7 );

} );

test( 'sentences pass with their magnitudes', () => {

	const stream = new FrameStream( { url: 'ws://unused' } );
	const seen = collect( stream );
	stream.receive( JSON.stringify( { type: 'sentence', agent: 'a', utterance: 'u', sentence: 0, start: 0, end: 1, magnitudes: { angry: 0.9 } } ) );
	assert.equal( seen[ 0 ][ 1 ].magnitudes.angry, 0.9 );

} );
